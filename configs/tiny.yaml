# A few minutes on 2 CPU cores: `mvfm rl fit --heads det,seg,dep --config configs/tiny.yaml --pretrained DIR`.
# Sections as in mvfm/rl/config.py; any field can still be overridden on the command line (key=value).
env:
  name: procroom
  rooms: [kitchen_01, bathroom_01]
  frame_size_px: 64
  max_steps: 50
  fixed_arrangement: true
  offline_cache_dir: runs/offline_cache
model:
  backbone: resnet18
  fused_channels: 32
  target_channels: 16
  joint_channels: 32
  lstm_input_size: 128
  hidden_size: 128
rl:
  num_envs: 2
  rollout_steps: 20
  meta: true
  lr: 0.0005
trainer:
  max_updates: 400
  checkpoint_every_updates: 100
  log_every_updates: 10
