# Backbone + seg/dep/det trained jointly (multi-task sum of losses) on every train floor plan: the paper's stack.
# No ImageNet weights exist offline, so the backbone starts from scratch unless backbone.weights_path is given.
experiment: pretrain-all
data:
  holdout_rooms_per_type: 2      # 20 train plans per type for fitting, 2 held out for validation
  train_views_per_room: 200      # 16000 training frames
  holdout_views_per_room: 50
  frame_size_px: 128
  batch_size: 32
  num_workers: 2
  style_augmentation: {method: reinhard, probability: 0.3}
backbone:
  name: resnet50
  out_channels: 1024
heads:
  seg: {class_weighting: median_frequency}   # objects fill ~10-20% of the frames: balance the classes
  det: {anchor_sizes_px: [24, 48, 96]}
loss_weights: {seg: 1.0, dep: 1.0, det: 1.0}
trainer:
  max_steps: 20000
  learning_rate: 0.001
  warmup_steps: 500
  val_every_n_steps: 1000
  checkpoint_every_n_steps: 1000
