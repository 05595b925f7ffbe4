name: nav
pretrain:
  target: all
  recipe: pretrain/nav.yaml
  overrides:
  - trainer.max_steps=1000
  - trainer.val_every_n_steps=1000
fit:
  heads: det,seg,dep
  config: configs/cpu_nav.yaml
  model: null
  pretrained: null
  overrides:
  - trainer.max_updates=5000
  - rl.imitation_updates=3750
eval:
  split: test
  episodes: null
  episodes_file: null
  max_steps: 200
  workers: 2
  agents:
  - random
  - oracle
