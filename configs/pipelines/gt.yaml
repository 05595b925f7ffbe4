# The ground-truth-perception bound in one command (2 CPU cores): no pretraining, the env's own semantic and depth
# ground truth in place of learned heads (configs/gt_nav.yaml) for 15,000 updates, 4.8M env steps (a budget in
# updates in place of configs/gt_nav.yaml's wall-clock limit), then the trained, random and oracle agents on the
# 1200 fixed test episodes (200-step limit), the episodes of configs/pipelines/nav.yaml.
#   mvfm pipeline configs/pipelines/gt.yaml --out runs/gt
name: gt
pretrain: null
fit:
  heads: none
  config: configs/gt_nav.yaml
  overrides: [trainer.max_steps=15000, trainer.max_time=null]
