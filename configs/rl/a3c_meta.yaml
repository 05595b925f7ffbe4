# A3C (10 workers) with meta-SGD (SAVN-style interaction loss, inner step every 6 steps).
num_envs: 10
rollout_steps: 20
gamma: 0.99
gae_tau: 1.0
lr: 0.0001
value_coef: 0.5
entropy_coef: 0.01
max_grad_norm: 40.0
meta: true
meta_every_steps: 6
meta_lr: 0.0001
meta_first_order: false
meta_adapt: [fusion, joint, actor]
feature_cache: true
feature_cache_mb: 1024
