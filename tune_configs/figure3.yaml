# The paper's main comparison (Sec. 3.1, Fig. 3) on one 2-CPU machine: CAST against STAS,
# QMIX, COMA and SQDDPG, with PPO on the true individual rewards (gt, the ceiling) and on the
# episodic return (episodic, the floor); N=3, classic (linear) and nonlinear MPE, 3 seeds,
# 500 iterations = 1M env steps per trial (the paper runs 2M: figure3_2m.yaml), greedy
# evaluation on 30 episodes every 10 iterations, every method at its own defaults. The learned
# rewards' other sign runs on seed 0 (paper Sec. 2.4: run both signs, keep the better; the
# report shows the choice). One trial at a time, so that wall times per trial compare: ~20 h
# of wall clock here, STAS's trials ~9 h of it (~70 min each: its learner waits for each of
# its fits of 50 updates of 256 episodes, decision "stas-network"; with the default bit
# dropout masks a trial took 4173 s, with torch's 7741 s, decision "stas-dropout-masks") and
# QMIX's ~5.5 h (~55 min each, alone on the machine; research log: where the baselines' time
# goes).
#   cast-rllib sweep tune_configs/figure3.yaml    (resume: the same command with --resume)
name: figure3
grid:
  method: [cast, gt, episodic, stas, coma, sqddpg, qmix]   # cheapest first: a partial sweep compares
  n_predators: [3]
  variant: [linear, nonlinear]
  seed: [0, 1, 2]
  sign: [1]
also:
  - {method: [cast, stas], seed: [0], sign: [-1]}
iterations: 500
checkpoint_every: 25
max_concurrent: 1
ppo:                       # the sampling/evaluation keys apply to the baselines too
  evaluation_interval: 10
  evaluation_episodes: 30
