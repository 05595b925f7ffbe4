# The settings the one-head recipes share (seg.yaml, det.yaml, dep.yaml name it in their `defaults`): 32-frame
# batches with FDA style augmentation, a resnet50 backbone, 10,000 steps. It names no head, so it is no recipe of
# its own.
data:
  batch_size: 32
  num_workers: 2
  style_augmentation: {method: fda, probability: 0.3}
backbone:
  name: resnet50
trainer:
  max_steps: 10000
  warmup_steps: 300
  val_every_n_steps: 1000
  checkpoint_every_n_steps: 1000
