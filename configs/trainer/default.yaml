# Lightning Trainer on the CPU, MLflow in sqlite, a checkpoint every 500 updates (all kept).
max_updates: 100000
checkpoint_every_updates: 500
run_dir: runs/rl
mlflow_uri: sqlite:///runs/mlflow.db
experiment: mvfm-rl
accelerator: cpu
devices: 1
strategy: auto
log_every_updates: 10
