# `make demo`'s RL stage (minutes on 2 CPU cores): the paper's three heads on one small room, an imitation stage
# (DAgger on the oracle's shortest-path actions, 800 updates) and then A3C on the shaped reward (200 updates).
# model.embed_norm puts each head's embedding and f_im at one scale (docs/decisions.md, "model.embed_norm").
#   mvfm rl fit --heads det,seg,dep --config configs/demo.yaml --pretrained DIR
env:
  rooms: [bathroom_01]
  frame_size_px: 64
  max_steps: 100
  fixed_arrangement: true
  reward_shaping_scale: 1.0
model:
  backbone: resnet18
  fuse_backbone: true
  embed_norm: true
  fused_channels: 32
  target_channels: 16
  joint_channels: 32
  lstm_input_size: 128
  hidden_size: 128
rl:
  num_envs: 8
  vector_env: sync
  meta: false
  lr: 0.002
  imitation_updates: 800
  imitation_coef: 0.5
trainer:
  num_threads: 1
  max_steps: 1000
  checkpoint_every_n_steps: 250
