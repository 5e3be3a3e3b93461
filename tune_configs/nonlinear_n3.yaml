# Headline comparison sized for one 2-CPU machine overnight (~8 h): the nonlinear N=3 task,
# CAST vs its ablations and the no-decomposition baseline, 3 seeds, both signs for learned
# rewards; 200 iterations (400k env steps) per trial, 2 trials at a time.
name: nonlinear_n3
grid:
  method: [cast, cast_l, gt, episodic]
  n_predators: [3]
  variant: [nonlinear]
  seed: [0, 1, 2]
  sign: [1, -1]
iterations: 200
checkpoint_every: 10
redistribution:
  async_fit: true
