experiment: pretrain-demo
data:
  room_types:
  - kitchen
  - living_room
  - bedroom
  - bathroom
  rooms_per_type: 2
  holdout_rooms_per_type: 1
  holdout_split: train
  train_views_per_room: 40
  holdout_views_per_room: 16
  frame_size_px: 64
  seed: 0
  modalities:
  - depth
  - semantic
  - boxes
  stereo_baseline_m: null
  object_view_fraction: 0.3
  holdout_object_view_fraction: null
  views_per_arrangement: 20
  max_frames_in_memory: 20000
  stream_buffer_shards: 16
  shard_size: 128
  cache_dir: null
  batch_size: 8
  num_workers: 0
  style_augmentation:
    method: none
    probability: 0.5
    fda_beta: 0.05
  external: []
backbone:
  name: resnet18
  out_channels: 256
  feature_stage: conv5
  weights_path: null
  checkpoint: null
  freeze: null
heads:
  seg:
    aspp_channels: 64
    class_weighting: targets
    target_class_weight: 5
  dep:
    decoder_channels:
    - 64
    - 32
    - 32
    - 16
    - 16
  det:
    anchor_sizes_px:
    - 16
    - 32
    - 48
    hidden_channels: 128
    rpn_channels: 128
    rois_per_image: 64
loss_weights: {}
trainer:
  max_steps: 800
  checkpoint_every_n_steps: 200
  log_every_n_steps: 10
  seed: 0
  num_threads: 1
  accelerator: cpu
  devices: 1
  progress_bar: true
  tracking_uri: sqlite:///runs/mlflow.db
  learning_rate: 0.002
  weight_decay: 0.0001
  warmup_steps: 10
  val_every_n_steps: 800
  precision: 32-true
show:
  num_frames: 4
  score_threshold: 0.3
