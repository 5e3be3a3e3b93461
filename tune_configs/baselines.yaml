# Baselines comparison (benchmarks/baselines.py): CAST, STAS, QMIX, COMA, SQDDPG, GT and the
# raw episodic reward on N=3 linear and nonlinear, 3 seeds, at a fixed budget that fits one
# 2-CPU machine (20 iterations x 2000 env steps = 40k env steps per trial, ~1 h in all).
# The paper's budget is 2M env steps per run: raise `iterations` (1000) on a cluster.
name: baselines
grid:
  method: [cast, stas, qmix, coma, sqddpg, gt, episodic]
  n_predators: [3]
  variant: [linear, nonlinear]
  seed: [0, 1, 2]
  sign: [1]
iterations: 20
checkpoint_every: 10
ppo:                       # the sampling/evaluation keys apply to the baselines too
  evaluation_interval: 5
  evaluation_episodes: 30
redistribution:
  async_fit: true
  fit_every: 5
  fit_batch_size: 256
