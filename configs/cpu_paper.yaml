# The paper-faithful MVFM recipe (Algorithm 1: det+seg+dep embeddings only, A3C + meta-SGD, the sparse reward,
# no imitation, the paper's learning rates) at the budget of configs/cpu_nav.yaml: the same 88 train floor plans
# (one arrangement each), the same pretrained stack, the same limits (8,000 updates of 16 envs x 20 steps =
# 2.56M env steps, or 1 h 35 min, whichever comes first), so the two differ only in the learning recipe:
#   mvfm pretrain all --recipe pretrain/cpu_nav.yaml --runs-dir runs/cpu_nav          # shared with cpu_nav
#   mvfm rl fit --heads det,seg,dep --config configs/cpu_paper.yaml --pretrained runs/cpu_nav/pretrain/latest.json
env:
  frame_size_px: 64
  fixed_arrangement: true
model:
  backbone: resnet18
  hidden_size: 256
  lstm_input_size: 256
rl:
  num_envs: 16
  vector_env: sync
  feature_table_mb: 12288
  feature_table_dir_mb: 20480
trainer:
  num_threads: 1
  max_steps: 8000
  max_time: "00:01:35:00"
  log_every_n_steps: 20
