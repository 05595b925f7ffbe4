experiment: pretrain-cells
data:
  room_types:
  - kitchen
  - living_room
  - bedroom
  - bathroom
  rooms_per_type: null
  holdout_rooms_per_type: 4
  holdout_split: val
  train_views_per_room: 400
  holdout_views_per_room: 128
  frame_size_px: 64
  seed: 0
  modalities:
  - depth
  - semantic
  - boxes
  stereo_baseline_m: null
  object_view_fraction: 0.3
  holdout_object_view_fraction: 0.0
  views_per_arrangement: 50
  max_frames_in_memory: 20000
  stream_buffer_shards: 16
  shard_size: 128
  cache_dir: null
  batch_size: 32
  num_workers: 0
  style_augmentation:
    method: none
    probability: 0.5
    fda_beta: 0.05
  external: []
backbone:
  name: resnet18
  out_channels: 256
  feature_stage: conv4
  weights_path: null
  checkpoint: null
  freeze: null
heads:
  seg:
    aspp_channels: 64
    class_weighting: median_frequency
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
    position_sensitive_size: 3
  cells: {}
loss_weights: {}
trainer:
  max_steps: 4000
  checkpoint_every_n_steps: 500
  log_every_n_steps: 25
  seed: 0
  num_threads: 2
  accelerator: cpu
  devices: 1
  progress_bar: true
  tracking_uri: sqlite:///runs/mlflow.db
  learning_rate: 0.002
  weight_decay: 0.0001
  warmup_steps: 100
  val_every_n_steps: 4000
  precision: 32-true
show:
  num_frames: 4
  score_threshold: 0.3
