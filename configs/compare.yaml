# The CPU-scale comparison of the experiments issue (`mvfm ablate`, docs/comparison.md): every model trains with
# this recipe and the same env-step budget. The recipe is the learning issue's best at the time (configs/cpu_nav.yaml's first version, on the
# runs/cpu_nav stack of pretrain/cpu_nav.yaml): 40 train floor plans (one fixed arrangement each), 64^2 frames,
# f_im fused beside the head embeddings, an imitation stage (DAgger on the oracle's actions) before A3C, shaped
# reward, 16 envs; its budget is 288,000 env steps per run (900 updates, the first 300 imitation) instead of
# cpu_nav's 50 minutes, sized so that 12 runs and their evaluations fit in about 2 hours on 2 cores with --jobs 2
# (two children at once, each at about 240 env steps/s in the imitation stage and 450 after it). A model name (--model) adds
# its own architecture, heads and meta-SGD (`mvfm models list`).
#   mvfm ablate --models A,D,a3c,savn --seeds 0,1,2 --config configs/compare.yaml --jobs 2 \
#     --pretrained runs/cpu_nav/pretrain/latest.json --episodes-file configs/compare_episodes.json \
#     --eval-max-steps 200 --offline-cache-dir runs/offline_cache --name compare
# configs/compare_episodes.json: the fixed test episodes (episodes_test.json) of two arrangements of each of the
# 16 unseen test floor plans, 193 episodes (one table fill per scene and stack, shared by every run).
env:
  name: procroom
  rooms: [kitchen_01, kitchen_02, kitchen_03, kitchen_04, kitchen_05, kitchen_06, kitchen_07, kitchen_08, kitchen_09, kitchen_10, living_room_01, living_room_02, living_room_03, living_room_04, living_room_05, living_room_06, living_room_07, living_room_08, living_room_09, living_room_10, bedroom_01, bedroom_02, bedroom_03, bedroom_04, bedroom_05, bedroom_06, bedroom_07, bedroom_08, bedroom_09, bedroom_10, bathroom_01, bathroom_02, bathroom_03, bathroom_04, bathroom_05, bathroom_06, bathroom_07, bathroom_08, bathroom_09, bathroom_10]
  frame_size_px: 64
  max_steps: 200
  fixed_arrangement: true
  reward_shaping_scale: 1.0
  offline_cache_dir: runs/offline_cache
model:
  backbone: resnet18
  fuse_backbone: true
  hidden_size: 256
  lstm_input_size: 256
rl:
  num_envs: 16
  vector_env: sync
  torch_threads: 1
  rollout_steps: 20
  lr: 0.001
  imitation_updates: 300
  imitation_coef: 0.2
  feature_table_mb: 8192
  feature_table_dir_mb: 16384
trainer:
  max_updates: 900
  max_env_steps: 288000
  checkpoint_every_updates: 100
  log_every_updates: 20
