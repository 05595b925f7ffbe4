# A few minutes on 2 CPU cores: `mvfm rl fit --heads det,seg,dep --config configs/tiny.yaml --pretrained DIR`.
# Composes the groups env/procroom_tiny.yaml and model/tiny.yaml; sections as in mvfm/rl/config.py; any field can
# still be overridden on the command line (key=value).
defaults:
  - env: procroom_tiny
  - model: tiny
rl:
  num_envs: 2
  lr: 0.0005
trainer:
  max_steps: 400
  checkpoint_every_n_steps: 100
