# figure3.yaml at the paper's budget, for a cluster (cluster/README.md): 1000 iterations = 2M
# env steps per trial, trials in parallel.
#   cast-rllib submit tune_configs/figure3_2m.yaml --address http://HEAD:8265 --mlflow-uri ...
# The paper's main comparison (Sec. 3.1, Fig. 3): CAST against STAS,
# QMIX, COMA and SQDDPG, with PPO on the true individual rewards (gt, the ceiling) and on the
# episodic return (episodic, the floor); N=3, classic (linear) and nonlinear MPE, 3 seeds,
# 1000 iterations = 2M env steps per trial, greedy
# evaluation on 30 episodes every 10 iterations, every method at its own defaults. The learned
# rewards' other sign runs on seed 0 (paper Sec. 2.4: run both signs, keep the better; the
# report shows the choice).
name: figure3_2m
grid:
  method: [cast, gt, episodic, stas, coma, sqddpg, qmix]   # cheapest first: a partial sweep compares
  n_predators: [3]
  variant: [linear, nonlinear]
  seed: [0, 1, 2]
  sign: [1]
also:
  - {method: [cast, stas], seed: [0], sign: [-1]}
iterations: 1000
checkpoint_every: 25
max_concurrent: null   # a cluster: as many trials at a time as it has room for
ppo:                       # the sampling/evaluation keys apply to the baselines too
  evaluation_interval: 10
  evaluation_episodes: 30
