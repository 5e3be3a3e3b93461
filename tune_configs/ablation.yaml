# Fig. A2's methods: CAST, CAST-L, CA-T and the ground-truth variants (GT, GT-trans, GT-team),
# linear and nonlinear, N = 3 and 6, 3 seeds.
name: ablation
grid:
  method: [cast, cast_l, ca_t, gt, gt_trans, gt_team]
  n_predators: [3, 6]
  variant: [linear, nonlinear]
  seed: [0, 1, 2]
  sign: [1, -1]
iterations: 300
checkpoint_every: 10
redistribution:
  async_fit: true
