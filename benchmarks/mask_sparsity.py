"""Does the causal mask separate? CAST's iVAE under mask settings, on one shared Phi_trans.

Random-policy Predator-Prey episodes with random prey (the decomposition benchmark's data:
``decomposition.py``'s section-3 budget per N unless ``--budget``), one Phi_trans fitted per
(N, variant) and cached, then for each setting the iVAE from the same fresh init (4 fits of a
quarter of the iVAE updates each, the first with the default restarts). Printed per setting:
pooled |Spearman| of the redistributed latent (the prior, ``phi_f``) and of the encoder
(``phi_enc``) against the true individual reward on 500 held-out episodes, the mask's AUROC,
the share of true reward dims the hard mask keeps and of the other dims it drops, the
smallest true and largest other entry of C. Ground truth is used for these metrics only.

    python benchmarks/mask_sparsity.py --n 3 --variant nonlinear \
        --settings '{"paper": {"mask_lr": null, "sparsity_lambda": 0.001}, "default": {}}'
"""

from __future__ import annotations

import argparse
import copy
import json
import pickle
import time
from pathlib import Path

import numpy as np
import torch

from cast_rllib.decomposition import CASTConfig, CASTModel
from cast_rllib.decomposition.metrics import causal_mask_auroc, spearman
from cast_rllib.envs.episodes import collect_env_episodes

PLAN = {3: (14000, 8000, 3000, 20), 6: (80000, 10000, 3000, 100)}  # decomposition.py's


def data(n: int, variant: str, episodes: int, cache: Path):
    path = cache / f"data_{n}_{variant}_{episodes}.pkl"
    if path.exists():
        return pickle.loads(path.read_bytes())
    train, _ = collect_env_episodes(episodes, seed=0, n_predators=n, variant=variant,
                                    prey_policy="random")
    test = collect_env_episodes(500, seed=1, n_predators=n, variant=variant,
                                prey_policy="random")
    path.write_bytes(pickle.dumps((train, *test)))
    return train, *test


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=3, choices=sorted(PLAN))
    ap.add_argument("--variant", default="nonlinear", choices=("linear", "nonlinear"))
    ap.add_argument("--settings", type=json.loads, default={"default": {}},
                    help="JSON {name: CASTConfig overrides}")
    ap.add_argument("--budget", default=None, metavar="EPISODES/TRANS/INV")
    ap.add_argument("--cache", default="/tmp/cast_mask_sparsity", help="data and Phi_trans")
    args = ap.parse_args()
    torch.set_num_threads(1)
    episodes, trans, inv, select_every = PLAN[args.n]
    if args.budget:
        episodes, trans, inv = map(int, args.budget.split("/"))
    cache = Path(args.cache)
    cache.mkdir(parents=True, exist_ok=True)
    train, test, truth = data(args.n, args.variant, episodes, cache)
    base_cfg = dict(obs_dim=train.obs_dim, n_actions=5, n_agents=args.n,
                    select_every=select_every)
    trans_path = cache / f"trans_{args.n}_{args.variant}_{episodes}_{trans}.pkl"
    if trans_path.exists():
        base = pickle.loads(trans_path.read_bytes())
    else:
        base = CASTModel(CASTConfig(**base_cfg))
        for _ in range(4):
            base.fit(train, trans_steps=trans // 4, inv_steps=0, batch_size=128)
        trans_path.write_bytes(pickle.dumps(base))
    print(f"N={args.n} {args.variant}: {episodes} episodes, {trans} Phi_trans / {inv} iVAE "
          "updates, batch 128\n")
    print("| setting | overrides | CAST phi_f | CAST phi_enc | AUROC | kept true | dropped "
          "other | min C true | max C other | s |\n|---|---|---|---|---|---|---|---|---|---|")
    true_mask = truth.causal_mask
    for name, overrides in args.settings.items():
        start = time.perf_counter()
        model = copy.deepcopy(base)
        model.config = CASTConfig(**base_cfg, **overrides)
        torch.manual_seed(12345)
        model.phi_inv = model._new_phi_inv()  # the same fresh iVAE init for every setting
        for _ in range(4):
            model.fit(train, trans_steps=0, inv_steps=inv // 4, batch_size=128)
        soft, hard = model.causal_mask(hard=False), model.causal_mask(hard=True).astype(bool)
        rho = [abs(spearman(model.individual_rewards(test, net), truth.individual, test.mask))
               for net in ("phi_f", "phi_enc")]
        print(f"| {name} | `{json.dumps(overrides)}` | {rho[0]:.3f} | {rho[1]:.3f} | "
              f"{causal_mask_auroc(soft, true_mask):.3f} | {hard[true_mask].mean():.0%} | "
              f"{1 - hard[~true_mask].mean():.0%} | {soft[true_mask].min():.2f} | "
              f"{soft[~true_mask].max():.2f} | {time.perf_counter() - start:.0f} |", flush=True)


if __name__ == "__main__":
    main()
