# ProcRoom training rooms in offline-graph mode (frames cached per state). Fields: mvfm/rl/config.py EnvConfig.
name: procroom
rooms: null
split: train
frame_size_px: 128
max_steps: 200
targets: null
step_penalty: -0.005
success_reward: 4.0
success_distance_m: 1.0
offline_cache_dir: runs/offline_cache
fixed_arrangement: false
