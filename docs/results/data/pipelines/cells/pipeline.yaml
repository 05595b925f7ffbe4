name: cells
pretrain:
  target: cells
  recipe: pretrain/cells.yaml
  overrides: []
fit:
  heads: cells
  config: configs/cells_nav.yaml
  model: null
  pretrained: null
  overrides:
  - trainer.max_steps=15000
  - trainer.max_time=null
eval:
  split: test
  episodes: null
  episodes_file: null
  max_steps: 200
  workers: 2
  agents:
  - random
  - oracle
