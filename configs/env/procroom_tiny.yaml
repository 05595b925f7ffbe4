# Two small training rooms, 64x64 frames, short episodes (tests and the demo).
name: procroom
rooms: [kitchen_01, bathroom_01]
frame_size_px: 64
max_steps: 50
fixed_arrangement: true
offline_cache_dir: runs/offline_cache
