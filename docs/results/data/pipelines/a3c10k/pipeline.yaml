name: a3c
pretrain: null
fit:
  heads: det,seg,dep
  config: configs/cpu_nav.yaml
  model: a3c
  pretrained: runs/nav10k/pretrain/latest.json
  overrides:
  - trainer.max_steps=10000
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
