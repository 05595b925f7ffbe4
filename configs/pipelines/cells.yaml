# The ground-truth-perception bound's policy on a learned head that predicts the bound's input, in one command
# (2 CPU cores):
#   mvfm pipeline configs/pipelines/cells.yaml --out runs/cells
# pretrain/cells.yaml (the cells head and its backbone on pretrain/nav.yaml's data), then configs/cells_nav.yaml
# (configs/gt_nav.yaml's policy on --heads cells) for the 15,000 updates of configs/pipelines/gt.yaml, then the
# trained, random and oracle agents on the 1200 fixed test episodes (200-step limit) of configs/pipelines/gt.yaml.
name: cells
pretrain:
  target: cells
  recipe: pretrain/cells.yaml
fit:
  heads: cells
  config: configs/cells_nav.yaml
  overrides: [trainer.max_steps=15000, trainer.max_time=null]
