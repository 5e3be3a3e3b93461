# The comparison at N=6 (nonlinear MPE): CAST against STAS, QMIX and the PPO floor and ceiling,
# 2 seeds, 500 iterations = 1M env steps per trial, one trial at a time on a 2-CPU machine.
#   cast-rllib sweep tune_configs/figure3_n6.yaml
name: figure3_n6
grid:
  method: [cast, gt, episodic, stas, qmix]   # cheapest first: a partial sweep compares
  n_predators: [6]
  variant: [nonlinear]
  seed: [0, 1]
  sign: [1]
iterations: 500
checkpoint_every: 25
max_concurrent: 1
ppo:
  evaluation_interval: 10
  evaluation_episodes: 30
