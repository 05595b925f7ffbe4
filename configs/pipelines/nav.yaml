# The CPU navigation recipe with learned perception, in one command (2 CPU cores):
#   mvfm pipeline configs/pipelines/nav.yaml --out runs/nav
# pretrain/nav.yaml (every train plan, streamed, held-out val plans), then configs/cpu_nav.yaml's policy on those
# heads for 10,000 updates (3,750 of them imitation), then the trained, random and oracle agents on the 1200 fixed
# test episodes (200-step limit).
name: nav
pretrain:
  target: all
  recipe: pretrain/nav.yaml
fit:
  heads: det,seg,dep
  config: configs/cpu_nav.yaml
  overrides: [trainer.max_steps=10000, rl.imitation_updates=3750]
eval:
  split: test
  max_steps: 200
  workers: 2
  agents: [random, oracle]
