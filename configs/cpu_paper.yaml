# The paper-faithful MVFM recipe (Algorithm 1: det+seg+dep embeddings only, A3C + meta-SGD, the sparse reward,
# no imitation, the paper's learning rates) at the budget of configs/cpu_nav.yaml's first version, on the 40 plans it
# then trained on and its pretrained stack, so the two differ only in the learning recipe (cpu_nav now trains on all 88):
#   mvfm rl fit --heads det,seg,dep --config configs/cpu_paper.yaml --pretrained runs/cpu_nav/pretrain/latest.json
# Measured on 2026-12-17 (README "What is not here"; beside cpu_nav.yaml on 2 cores): 727k env steps in 50 min, SR 9.0%
# [5.8, 13.8] / SPL 4.5% on the first 200 test episodes, 10.0% on seen train plans; it learns to say Done early.
env:
  name: procroom
  rooms: [kitchen_01, kitchen_02, kitchen_03, kitchen_04, kitchen_05, kitchen_06, kitchen_07, kitchen_08, kitchen_09, kitchen_10, living_room_01, living_room_02, living_room_03, living_room_04, living_room_05, living_room_06, living_room_07, living_room_08, living_room_09, living_room_10, bedroom_01, bedroom_02, bedroom_03, bedroom_04, bedroom_05, bedroom_06, bedroom_07, bedroom_08, bedroom_09, bedroom_10, bathroom_01, bathroom_02, bathroom_03, bathroom_04, bathroom_05, bathroom_06, bathroom_07, bathroom_08, bathroom_09, bathroom_10]
  frame_size_px: 64
  max_steps: 200
  fixed_arrangement: true
  offline_cache_dir: runs/offline_cache
model:
  backbone: resnet18
  hidden_size: 256
  lstm_input_size: 256
rl:
  num_envs: 16
  vector_env: sync
  torch_threads: 1
  rollout_steps: 20
  feature_table_mb: 8192
trainer:
  max_updates: 200000
  max_time: "00:00:50:00"
  checkpoint_every_updates: 250
  log_every_updates: 20
