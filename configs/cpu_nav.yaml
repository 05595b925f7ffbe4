# The CPU navigation recipe of the learning issue (~75 min on 2 cores, pretraining included):
#   mvfm pretrain all --recipe pretrain/cpu_nav.yaml --runs-dir runs/cpu_nav            # 22 min measured (loaded)
#   mvfm rl fit --heads det,seg,dep --config configs/cpu_nav.yaml --pretrained runs/cpu_nav/pretrain/latest.json
# Versus the paper's recipe: f_im is fused beside the head embeddings (model.fuse_backbone), an imitation stage
# (DAgger on the oracle's actions) precedes A3C, the reward is shaped by geodesic progress, no meta-SGD.
# Measured (README "What is not here"): SR 11.7% [5.8, 22.2] on 60 test episodes vs random 1.7%; 3.3% on its own
# train rooms. Far from the goal; the first ~20 min of rl fit fill the 8 plans' feature tables.
env:
  name: procroom
  rooms: [kitchen_01, kitchen_02, living_room_01, living_room_02, bedroom_01, bedroom_02, bathroom_01, bathroom_02]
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
  num_envs: 10
  vector_env: sync
  overlap: true
  torch_threads: 1
  rollout_steps: 20
  meta: false
  lr: 0.001
  imitation_updates: 300
  imitation_coef: 0.2
  feature_table_mb: 8192
trainer:
  max_updates: 200000
  max_time: "00:00:52:00"
  checkpoint_every_updates: 500
  log_every_updates: 20
