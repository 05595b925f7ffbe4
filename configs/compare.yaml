# The CPU-scale comparison (`mvfm ablate`, docs/comparison.md): every model trains with this recipe and the same
# env-step budget, on the pretrained stack given with --pretrained. The recipe is configs/cpu_nav.yaml's: all
# 88 train floor plans (one fixed arrangement each), 64^2 frames, f_im fused beside the head embeddings with
# embed_norm, an imitation stage (DAgger on the oracle's actions, 3/4 of the updates as in cpu_nav) before A3C,
# shaped reward, 16 envs. Its budget is 384,000 env steps per run (1,200 updates, the first 900 imitation) instead
# of cpu_nav's 8,000 updates (docs/decisions.md says how it is sized). A model name (--model) adds its own
# architecture, heads and meta-SGD (`mvfm models list`).
#   mvfm ablate --models A,D,a3c,savn --seeds 0,1,2 --config configs/compare.yaml --jobs 2 \
#     --pretrained runs/nav/pretrain/latest.json --split test --eval-max-steps 200 --name nav10k-cmp \
#     trainer.num_threads=1
# --episodes-file configs/compare_episodes.json --offline-cache-dir runs/offline_cache evaluates instead on the
# fixed test episodes (episodes_test.json) of two arrangements of each of the 16 unseen test floor plans, 193
# episodes, from offline graphs (one table fill per scene and stack, shared by every run).
# Below: only what differs from configs/cpu_nav.yaml.
defaults:
  - cpu_nav
rl:
  meta: true                    # the schema's default: each model's --model sets meta-SGD
  imitation_updates: 900
  feature_table_dir_mb: 20480   # D's and A's train tables and both models' test-scene tables
trainer:
  max_steps: 1200
  max_env_steps: 384000
  max_time: null                # the budget is env steps, not time
  checkpoint_every_n_steps: 100
