# Tiny recipe for tests: 64x64 frames, a slim resnet18 stack, a couple of minutes on 2 CPU cores.
# `mvfm pretrain all --recipe pretrain/tiny.yaml` trains backbone + seg/dep/det jointly.
experiment: pretrain-tiny
data:
  rooms_per_type: 2            # 8 training floor plans (2 per room type) ...
  holdout_rooms_per_type: 1    # ... and 4 other train floor plans held out for validation
  train_views_per_room: 40     # 320 training frames
  holdout_views_per_room: 16   # 64 held-out frames
  frame_size_px: 64
  batch_size: 8
  shard_size: 128
backbone:
  out_channels: 256            # slimmer f_im than the paper's 1024 so CPU steps stay short
heads:
  seg: {aspp_channels: 64, class_weighting: median_frequency}
  dep: {decoder_channels: [64, 32, 32, 16, 16]}
  det:
    anchor_sizes_px: [16, 32, 48]   # objects in 64x64 frames are small
    hidden_channels: 128
    rpn_channels: 128
    rois_per_image: 64
trainer:
  max_steps: 120
  learning_rate: 0.002
  warmup_steps: 10
  val_every_n_steps: 120
  checkpoint_every_n_steps: 60
  log_every_n_steps: 10
  accelerator: cpu
  num_threads: 1               # 2 threads thrash when the CPU is shared; 1 is the robust choice
