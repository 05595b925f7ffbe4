# The demo's pretraining (`mvfm demo`, stage 2): backbone + seg/dep/det jointly on 64x64 frames of 8 train plans
# (320 frames, every heading and horizon), held out on 64 frames of 4 other train plans; a few minutes on 2 cores.
#   mvfm pretrain all --recipe pretrain/demo.yaml
# A third of the views face an object (in training and held-out frames alike). Seg weighs the navigation-target
# classes 5x and keeps the background at full weight (median-frequency weighting trades pixel accuracy and
# per-cell label fractions for rare classes, below the majority predictor at this scale); 800 steps.
# docs/results/perception.md ("demo") has its held-out figures beside the trivial predictors.
experiment: pretrain-demo
data:
  rooms_per_type: 2
  holdout_rooms_per_type: 1
  train_views_per_room: 40
  holdout_views_per_room: 16
  object_view_fraction: 0.3
  frame_size_px: 64
  batch_size: 8
  shard_size: 128
backbone:
  out_channels: 256
heads:
  seg: {aspp_channels: 64, class_weighting: targets, target_class_weight: 5}
  dep: {decoder_channels: [64, 32, 32, 16, 16]}
  det:
    anchor_sizes_px: [16, 32, 48]
    hidden_channels: 128
    rpn_channels: 128
    rois_per_image: 64
trainer:
  max_steps: 800
  learning_rate: 0.002
  warmup_steps: 10
  val_every_n_steps: 800
  checkpoint_every_n_steps: 200
  log_every_n_steps: 10
  accelerator: cpu
  num_threads: 1
