name: nav
pretrain:
  target: all
  recipe: pretrain/nav.yaml
  overrides: []
fit:
  heads: det,seg,dep
  config: configs/cpu_nav.yaml
  model: null
  pretrained: null
  overrides:
  - trainer.max_updates=10000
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
