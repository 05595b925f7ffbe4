# SUPERSEDED by configs/cpu_nav.yaml (the best CPU recipe); kept so that old runs resolve.
# A longer CPU run: the paper's MVFM (det,seg,dep + meta-SGD, LSTM 512) at 64x64 on 8 train floor plans (2 per room
# type), in offline-graph mode with whole-scene feature tables, the collector thread overlapping the learner.
#   mvfm rl fit --heads det,seg,dep --config configs/cpu_long.yaml --pretrained runs/pretrain/<run>
env:
  rooms: [kitchen_01, kitchen_02, living_room_01, living_room_02, bedroom_01, bedroom_02, bathroom_01, bathroom_02]
  frame_size_px: 64
  max_steps: 100
  fixed_arrangement: true
model:
  backbone: resnet18
rl:
  vector_env: sync
  lr: 0.0005
  feature_table_mb: 8192
trainer:
  num_threads: 1
  max_steps: 200000
  log_every_n_steps: 20
