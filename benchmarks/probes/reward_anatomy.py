"""Where the pooled Spearman of a Phi_trans comes from: catch and non-catch agent-steps
(prints markdown tables; benchmarks/README.md, "Reward anatomy").

In Predator-Prey the individual reward is r = -0.1 * distance to the nearest prey + 10 per catch
(cast_rllib/envs/predator_prey.py). The first table splits the variance of Q on the 500 held-out
random-policy episodes of decomposition.py (seed 1) into the steps where some predator catches
and the rest; the second reads, for every saved model state given (trans_probe.py's ``--state``
files, or any ``{"model": CASTModel.state_dict()}`` / bare state dict), how its transformed
rewards r_tilde rank the true r: pooled (CAST-L's column), per agent, on non-catch agent-steps
only, and as a detector of catch agent-steps (AUROC); and against the true transformed reward
g(r)_n. Ground truth is used for these metrics only.

    python benchmarks/probes/reward_anatomy.py --agents 15 /tmp/seed0.pt /tmp/seed1.pt
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

from cast_rllib.decomposition import CASTConfig, CASTModel
from cast_rllib.decomposition.metrics import causal_mask_auroc, return_r2, spearman
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/
from decomposition import test_data  # benchmarks/decomposition.py


def q_variance_split(test, truth) -> tuple[float, float, float]:
    """(share of agent-steps at a step with a catch, squared correlation of Q with the summed
    true r_tilde of the catch steps, and with that of the other steps)."""
    catch_step = (truth.catches > 0).any(axis=-1) & test.mask  # [B, T]
    rt = truth.transformed * test.mask[..., None]
    q_catch = (rt * catch_step[..., None]).sum(axis=(1, 2))
    q_rest = (rt * ~catch_step[..., None]).sum(axis=(1, 2))
    q = test.episode_return
    return (float(catch_step.sum() / test.mask.sum()), float(np.corrcoef(q, q_catch)[0, 1] ** 2),
            float(np.corrcoef(q, q_rest)[0, 1] ** 2))


def anatomy(model: CASTModel, test, truth) -> dict[str, float]:
    """The second table's columns for ``model``'s Phi_trans on ``test``."""
    rt = model.transformed_rewards(test)
    r, mask = truth.individual, test.mask
    real = np.broadcast_to(mask[..., None], r.shape)
    catch = (truth.catches > 0) & real
    rest = real & ~catch
    return {
        "updates": model.trans_updates,
        "R^2": return_r2(rt, test.episode_return, mask),
        "pooled": spearman(rt, r, mask),
        "per agent": float(np.mean(spearman(rt, r, mask, per_agent=True))),
        "non-catch": spearman(rt[rest], r[rest]),
        "catch AUROC": causal_mask_auroc(rt[real], catch[real]),  # any scores vs a truth mask
        "vs g(r) non-catch": spearman(rt[rest], truth.transformed[rest]),
    }


def load(path: str) -> CASTModel:
    """A CASTModel from a saved state (its own config: structural keys always agree)."""
    saved = torch.load(path, weights_only=False)
    state = saved.get("model", saved)
    model = CASTModel(CASTConfig.from_saved(state["config"]))
    model.load_state_dict(state)
    return model


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--agents", type=int, default=15)
    ap.add_argument("--variant", default="nonlinear", choices=("linear", "nonlinear"))
    ap.add_argument("states", nargs="*", help="saved model states to read")
    args = ap.parse_args()
    torch.set_num_threads(1)
    models = [load(path) for path in args.states]
    test, truth = test_data(args.agents, args.variant, "random")
    share, r2_catch, r2_rest = q_variance_split(test, truth)
    print(f"N={args.agents} {args.variant}, 500 held-out random-policy episodes\n\n"
          "| steps with a catch | R^2 of Q by their g(r) sum | R^2 of Q by the other steps' |\n"
          f"|---|---|---|\n| {share:.3f} | {r2_catch:.3f} | {r2_rest:.3f} |\n")
    if not models:
        return
    rows = [(path, anatomy(model, test, truth)) for path, model in zip(args.states, models)]
    keys = list(rows[0][1])
    print("| state | " + " | ".join(keys) + " |\n|" + "---|" * (len(keys) + 1))
    for path, row in rows:
        cells = [f"{v}" if isinstance(v, int) else f"{v:.3f}" for v in row.values()]
        print(f"| {path} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
