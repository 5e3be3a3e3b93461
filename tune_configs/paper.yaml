# The paper's full grid (Fig. 3 / Fig. A2 / Table A1): every method x N 3/6/15 x
# linear/nonlinear x 3 seeds x both signs where the method has one, at paper budgets
# (1000 iterations of 2000 env steps = 2M env steps per trial). Meant for a cluster
# (cluster/README.md): 10 method/sign combinations x 6 tasks x 3 seeds = 180 trials.
name: paper
grid:
  method: [cast, cast_l, ca_t, gt, gt_trans, gt_team, episodic]
  n_predators: [3, 6, 15]
  variant: [linear, nonlinear]
  seed: [0, 1, 2]
  sign: [1, -1]
iterations: 1000
checkpoint_every: 25
max_failures: 3
redistribution:
  fit_every: 1        # Algorithm 1 fits every epoch
  trans_steps: 50     # Table A3
  inv_steps: 60       # Table A3
  fit_batch_size: 512  # I.4: 512 trajectories per minibatch
