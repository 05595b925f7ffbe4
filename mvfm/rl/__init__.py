"""Navigation policy learning: the MVFM policy (model.py), A3C + meta-SGD (a3c.py), rollouts (envs.py,
rollout.py), the Lightning wrapper (lightning.py), configs (config.py), ``mvfm rl fit`` (fit.py) and the
evaluation agent (agent.py). Importing this package imports nothing heavy."""
