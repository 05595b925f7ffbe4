# Pretraining at the scale the RL stage renders: backbone + seg/dep/det jointly at the RL frame size (64x64) on
# every train floor plan (88; 400 frames each from 8 random arrangements, over all headings and horizons, 30% of
# them near a visible target object), streamed from disk. Held-out metrics come from 2,048 frames of the 16 val
# plans at uniformly random states, the views an agent has.
#   mvfm pretrain all --recipe pretrain/nav.yaml --runs-dir runs/nav
experiment: pretrain-nav
data:
  holdout_split: val
  holdout_rooms_per_type: 4
  train_views_per_room: 400
  holdout_views_per_room: 128
  frame_size_px: 64
  object_view_fraction: 0.3
  holdout_object_view_fraction: 0.0
  views_per_arrangement: 50
  batch_size: 32
  shard_size: 128
backbone:
  out_channels: 256
  feature_stage: conv4
heads:
  seg: {aspp_channels: 64, class_weighting: median_frequency}
  dep: {decoder_channels: [64, 32, 32, 16, 16]}
  det:
    anchor_sizes_px: [16, 32, 48]
    hidden_channels: 128
    rpn_channels: 128
    rois_per_image: 64
    position_sensitive_size: 3
trainer:
  max_steps: 4000
  learning_rate: 0.002
  val_every_n_steps: 4000
  log_every_n_steps: 25
  accelerator: cpu
  num_threads: 2
