# The f_im-only rung of the ladder (2 CPU cores): the a3c model (backbone features and the target embedding, no
# heads) on the backbone that configs/pipelines/nav.yaml pretrained, configs/cpu_nav.yaml's policy settings and
# budget, then the trained, random and oracle agents on the same 1200 test episodes. Run the nav pipeline first:
#   mvfm pipeline configs/pipelines/nav.yaml --out runs/nav
#   mvfm pipeline configs/pipelines/a3c.yaml --out runs/a3c
name: a3c
pretrain: null
fit:
  model: a3c
  pretrained: runs/nav/pretrain/latest.json
  overrides: [trainer.max_steps=10000, rl.imitation_updates=3750]
