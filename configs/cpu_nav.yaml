# The CPU navigation recipe with learned perception (pretraining, table fills and fit within 2 hours on 2 cores):
#   mvfm pretrain all --recipe pretrain/cpu_nav.yaml --runs-dir runs/cpu_nav          # conv4 resnet18
#   mvfm rl fit --heads det,seg,dep --config configs/cpu_nav.yaml --pretrained runs/cpu_nav/pretrain/latest.json
# What it changes against the paper's recipe (docs/decisions.md, "configs/cpu_nav.yaml"): f_im is fused beside the
# head embeddings (model.fuse_backbone), each block of the joint map normalised on its own (model.embed_norm), a long
# imitation stage (DAgger on the oracle's actions, 6000 of the 8000 updates) precedes A3C, the reward is shaped by
# geodesic progress, no meta-SGD; the backbone ends at conv4 (pretrain/cpu_nav.yaml). It trains on all 88 train
# floor plans (one arrangement each, 549,824 states). The policy's settings are otherwise those of
# configs/gt_nav.yaml, the ground-truth-perception bound. max_time keeps pretraining + fit within 2 hours.
env:
  frame_size_px: 64
  fixed_arrangement: true
  reward_shaping_scale: 1.0
model:
  backbone: resnet18
  fuse_backbone: true
  embed_norm: true
  hidden_size: 256
  lstm_input_size: 256
rl:
  num_envs: 16
  vector_env: sync
  meta: false
  lr: 0.001
  imitation_updates: 6000
  imitation_coef: 0.2
  feature_table_mb: 12288       # bounds tables held in memory only: the 88 plans' 7.9 GiB are memory-mapped from disk
  feature_table_dir_mb: 16384
trainer:
  num_threads: 1
  max_steps: 8000
  max_time: "00:01:35:00"
  checkpoint_every_n_steps: 250
  log_every_n_steps: 20
