# Smoke sweep: 2 methods x 2 seeds on 3-predator nonlinear Predator-Prey, a few iterations.
# Minutes on a 2-CPU machine (trials run 2 at a time, 1 CPU each).
name: smoke
grid:
  method: [cast, episodic]
  n_predators: [3]
  variant: [nonlinear]
  seed: [0, 1]
  sign: [1]
iterations: 4
checkpoint_every: 1
max_failures: 2
ppo:
  evaluation_episodes: 10
  num_envs_per_env_runner: 40
redistribution:
  warmup_episodes: 80
  fit_every: 2
  trans_steps: 20
  inv_steps: 20
  fit_batch_size: 128
