# The CPU-scale comparison of the experiments issue (`mvfm ablate`, docs/comparison/README.md): every model trains
# with this recipe and the same env-step budget. The learning recipe of the learning issue (configs/demo.yaml):
# f_im fused beside the head embeddings, an imitation stage (DAgger on the oracle) before A3C, shaped reward;
# one fixed arrangement of one train floor plan per room type, 64^2 frames. A model name (--model) adds its own
# architecture, heads and meta-SGD (`mvfm models list`).
#   mvfm ablate --models A,D,a3c,savn --seeds 0,1,2 --config configs/compare.yaml \
#     --pretrained runs/cpu_nav/pretrain/latest.json --episodes-file configs/compare_episodes.json \
#     --offline-cache-dir runs/offline_cache --name compare
env:
  name: procroom
  rooms: [kitchen_01, living_room_01, bedroom_01, bathroom_01]
  frame_size_px: 64
  max_steps: 100
  fixed_arrangement: true
  reward_shaping_scale: 1.0
  offline_cache_dir: runs/offline_cache
model:
  backbone: resnet18
  fuse_backbone: true
  fused_channels: 32
  target_channels: 16
  joint_channels: 32
  lstm_input_size: 128
  hidden_size: 128
rl:
  num_envs: 8
  vector_env: sync
  torch_threads: 1
  rollout_steps: 20
  lr: 0.002
  imitation_updates: 100
  imitation_coef: 0.5
trainer:
  max_updates: 200
  max_env_steps: 32000
  checkpoint_every_updates: 50
  log_every_updates: 10
