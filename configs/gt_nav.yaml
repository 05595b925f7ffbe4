# The ground-truth-perception bound at scale: all 88 train floor plans (one arrangement each), 64^2, the env's own
# semantic and depth ground truth in place of learned heads, imitation of the oracle (DAgger) then A3C on the
# shaped reward, no meta-SGD. The first run renders the plans' offline graphs and fills their tables; later runs
# load them from runs/offline_cache and the table store.
#   mvfm rl fit --heads none --config configs/gt_nav.yaml
env:
  frame_size_px: 64
  fixed_arrangement: true
  reward_shaping_scale: 1.0
  options: {ground_truth_frames: true}
model:
  backbone: ground_truth
  hidden_size: 256
  lstm_input_size: 256
heads:
  names: []
rl:
  num_envs: 16
  vector_env: sync
  meta: false
  lr: 0.001
  imitation_updates: 400
  imitation_coef: 0.2
  feature_table_mb: 8192
trainer:
  num_threads: 1
  max_steps: 200000
  max_time: "00:00:55:00"
  checkpoint_every_n_steps: 250
  log_every_n_steps: 20
