name: gt
pretrain: null
fit:
  heads: none
  config: configs/gt_nav.yaml
  model: null
  pretrained: null
  overrides:
  - trainer.max_updates=15000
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
