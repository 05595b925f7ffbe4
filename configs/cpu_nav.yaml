# The CPU navigation recipe of the learning issue, with learned perception (2 hours on 2 cores, pretraining included):
#   mvfm pretrain all --recipe pretrain/cpu_nav.yaml --runs-dir runs/cpu_nav          # 20 min, conv4 resnet18
#   mvfm rl fit --heads det,seg,dep --config configs/cpu_nav.yaml --pretrained runs/cpu_nav/pretrain/latest.json
# What it changes against the paper's recipe, each measured in the learning issue's note: f_im is fused beside the
# head embeddings (model.fuse_backbone), each block of the joint map normalised on its own (model.embed_norm), a long
# imitation stage (DAgger on the oracle's actions, 6000 of the 8000 updates) precedes A3C, the reward is shaped by
# geodesic progress, no meta-SGD; the backbone ends at conv4 (pretrain/cpu_nav.yaml), which fills the feature
# tables of 40 floor plans (250k states) in about 8 minutes instead of 14 (17 min beside another job). The settings
# of the policy are otherwise those of configs/gt_nav.yaml, the ground-truth-perception bound.
# Measured on 2026-12-17 (README "What is not here"; AMD EPYC, 2 cores, AVX2, feature tables already on disk,
# shared with lighter jobs): 8000 updates / 2.56M env steps in 48 min. All 1200 test episodes (unseen plans, 200-step
# limit): SR 30.3% [27.8, 33.0] / SPL 16.5% [14.9, 18.2]; the first 200: 22.5% [17.3, 28.7] / 13.2% [9.5, 17.0];
# the comparison's 193 (configs/compare_episodes.json): 33.2% [26.9, 40.1] / 17.4%; 160 episodes of 16 of its train
# plans: 72.5% [65.1, 78.8] / 50.9%. The recipe's first version (400 DAgger updates of 5073, no embed_norm), on the
# last three: 21.5% / 9.1%, 23.8% / 9.1% and 23.8% / 11.8%. So it now fits its 40 plans and generalises only partly
# past them. max_time keeps pretraining + fit within 2 hours.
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
  embed_norm: true
  hidden_size: 256
  lstm_input_size: 256
rl:
  num_envs: 16
  vector_env: sync
  torch_threads: 1
  rollout_steps: 20
  meta: false
  lr: 0.001
  imitation_updates: 6000
  imitation_coef: 0.2
  feature_table_mb: 8192
trainer:
  max_updates: 8000
  max_time: "00:01:35:00"
  checkpoint_every_updates: 250
  log_every_updates: 20
