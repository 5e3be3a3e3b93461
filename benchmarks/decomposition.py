"""CAST decomposition benchmark: fit throughput and recovery quality (prints markdown tables).

1. Fit throughput (trajectories/s) of Phi_trans and Phi_inv updates, N = 3/6/15 (env shapes).
2. Synthetic nonlinear mixture: Spearman vs fitting steps, CAST vs CAST-L.
3. Random-policy Predator-Prey episodes (uniform random predators; ``--prey random``, with 5x
   the catches, or the env's default ``flee``), N = 3/6/15, linear and nonlinear: pooled
   |Spearman| on held-out episodes of CAST (latent r) and CAST-L (Phi_trans's r_tilde) against
   the true individual reward, and the causal-mask AUROC; beside them the |Spearman| of the
   *true* transformed reward g(r)_n (the most CAST-L can reach: a perfect Phi_trans; CAST can
   reach 1). With ``--obs-vectors`` the N=15 row trains on a stream of fresh episodes
   (benchmarks/streaming.py) instead of a fixed buffer.
4. N=3 nonlinear: Spearman vs number of training episodes.
5. STAS beside CAST on the same data and budget (synthetic and N=3 env episodes), and the fit
   throughput ratio CAST / STAS.

Spearman is |rho| (the sign is not identifiable). Ground truth is used for these metrics only.

    python benchmarks/decomposition.py [--threads 1] [--scale 1.0]
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable

import numpy as np
import torch

from cast_rllib.decomposition import (CASTConfig, CASTModel, STASConfig, STASModel,
                                      TrajectoryBatch)
from cast_rllib.decomposition.metrics import causal_mask_auroc, return_r2, spearman
from cast_rllib.decomposition.synthetic import synthetic_batch
from cast_rllib.envs.episodes import collect_env_episodes
from cast_rllib.envs.mixtures import nonlinear_mixture
from cast_rllib.envs import PredatorPreyEnv
from streaming import StreamSpec, ivae_stage, stream  # benchmarks/streaming.py

STREAM_CHUNK = 2000  # episodes per fresh chunk of a streamed row
INV_EPISODES = 20000  # fresh episodes of a streamed row's iVAE stage


def fit_throughput(n_agents: int, batch_size: int = 512, steps: int = 10) -> tuple[float, float]:
    obs_dim = PredatorPreyEnv(n_predators=n_agents).observation_space("predator_0").shape[0]
    rng = np.random.default_rng(0)
    b = 2 * batch_size
    batch = TrajectoryBatch(rng.normal(size=(b, 25, n_agents, obs_dim)).astype(np.float32),
                            rng.integers(0, 5, (b, 25, n_agents)),
                            rng.normal(size=b).astype(np.float32))
    model = CASTModel(CASTConfig(obs_dim=obs_dim, n_actions=5, n_agents=n_agents,
                                 val_fraction=0.0, inv_restarts=1))
    model.fit(batch, trans_steps=2, inv_steps=2, batch_size=batch_size)
    t0 = time.perf_counter()
    model.fit(batch, trans_steps=steps, inv_steps=0, batch_size=batch_size)
    t1 = time.perf_counter()
    model.fit(batch, trans_steps=0, inv_steps=steps, batch_size=batch_size)
    t2 = time.perf_counter()
    return steps * batch_size / (t1 - t0), steps * batch_size / (t2 - t1)


def evaluate(model: CASTModel, test: TrajectoryBatch, truth) -> tuple[float, float, float,
                                                                    float, float, str]:
    """(CAST |rho| with phi_enc, with phi_f, CAST-L |rho|, mask AUROC, Phi_trans's held-out
    R^2 of Q, signed per-agent CAST rho), each output computed once.

    The R^2 of Q explained by sum_t sum_n r_tilde is label-free; the signed per-agent Spearman
    shows an inconsistent latent orientation across agents (mixed signs), which the pooled
    figure cannot tell from no signal."""
    r, r_tilde = model.individual_rewards(test), model.transformed_rewards(test)
    cast = abs(spearman(r, truth.individual, test.mask))
    cast_f = abs(spearman(model.individual_rewards(test, "phi_f"), truth.individual, test.mask))
    cast_l = abs(spearman(r_tilde, truth.individual, test.mask))
    auroc = causal_mask_auroc(model.causal_mask(hard=False), truth.causal_mask)
    r2 = return_r2(r_tilde, test.episode_return, test.mask)
    rho = spearman(r, truth.individual, test.mask, per_agent=True)
    return cast, cast_f, cast_l, auroc, r2, "/".join(f"{v:+.2f}" for v in rho)


def _cast(data: TrajectoryBatch, seed: int, options: dict) -> CASTModel:
    return CASTModel(CASTConfig(obs_dim=data.obs_dim, n_actions=5, n_agents=data.n_agents,
                                seed=seed, **options))


def fit_and_evaluate(train, test, truth, trans_steps: int, inv_steps: int, chunks: int = 4,
                     seed: int = 0, batch_size: int = 128, options: dict | None = None,
                     trace: Callable | None = None):
    """``chunks`` interleaved fits (Algorithm 1), then :func:`evaluate`'s columns and the fit
    seconds; ``trace(trans_done, inv_done, columns)`` is called after every fit but the last
    (``--trace``; its evaluation is not counted in the seconds)."""
    model = _cast(train, seed, options or {})
    seconds = 0.0
    for k in range(1, chunks + 1):
        start = time.perf_counter()
        model.fit(train, trans_steps=trans_steps // chunks, inv_steps=inv_steps // chunks,
                  batch_size=batch_size)
        seconds += time.perf_counter() - start
        if trace is not None and k < chunks:
            trace(k * (trans_steps // chunks), k * (inv_steps // chunks),
                  evaluate(model, test, truth))
    return (*evaluate(model, test, truth), seconds)


def stream_fit_and_evaluate(spec: StreamSpec, test, truth, episodes: int, trans_steps: int,
                            inv_steps: int, inv_episodes: int, chunks: int = 4, seed: int = 0,
                            batch_size: int = 128, options: dict | None = None):
    """``fit_and_evaluate``'s row from fresh episodes (streaming.py): Phi_trans on
    ``n = episodes // spec.chunk`` chunks, each fitted once with an equal share of
    ``trans_steps`` (the first ``trans_steps % n`` chunks one update more, so all of them are
    done; held-out selection off), then the iVAE on ``inv_episodes`` fresh episodes in
    ``chunks`` fits (selection on). The seconds include waiting for rollouts."""
    options = options or {}
    model = _cast(test, seed, {**options, "val_fraction": 0.0})
    n_chunks = max(1, episodes // spec.chunk)
    start = time.perf_counter()
    per_chunk, extra = divmod(trans_steps, n_chunks)
    source = stream(spec)
    for i in range(n_chunks):
        _, chunk = next(source)
        if per_chunk + (i < extra):
            model.fit(chunk, trans_steps=per_chunk + (i < extra), inv_steps=0,
                      batch_size=batch_size)
    source.close()
    staged, train = ivae_stage(model, spec, inv_episodes, options.get("select_every", 50))
    for _ in range(chunks):
        staged.fit(train, trans_steps=0, inv_steps=inv_steps // chunks, batch_size=batch_size)
    return (*evaluate(staged, test, truth), time.perf_counter() - start)


def stas_vs_cast(train, test, truth, updates: int, batch_size: int = 128) -> tuple:
    """(CAST rho, STAS rho, CAST traj/s, STAS traj/s) at ``updates`` updates each (CAST:
    ``updates`` Phi_trans + ``updates`` Phi_inv)."""
    d, n = train.obs_dim, train.n_agents
    cast = CASTModel(CASTConfig(obs_dim=d, n_actions=5, n_agents=n))
    stas = STASModel(STASConfig(obs_dim=d, n_actions=5, n_agents=n))
    t0 = time.perf_counter()
    for _ in range(4):
        cast.fit(train, trans_steps=updates // 4, inv_steps=updates // 4, batch_size=batch_size)
    t1 = time.perf_counter()
    for _ in range(4):
        stas.fit(train, trans_steps=updates // 4, batch_size=batch_size)
    t2 = time.perf_counter()
    rho_c = abs(spearman(cast.individual_rewards(test), truth.individual, test.mask))
    rho_s = abs(spearman(stas.individual_rewards(test), truth.individual, test.mask))
    return rho_c, rho_s, 2 * updates * batch_size / (t1 - t0), updates * batch_size / (t2 - t1)


def test_data(n: int, variant: str, prey: str):
    """(test, test truth): the 500 held-out episodes of every section (seed 1)."""
    return collect_env_episodes(500, seed=1, n_predators=n, variant=variant, prey_policy=prey)


def with_obs_vectors(options: dict, n: int, wanted: bool) -> dict:
    """``options`` plus, if ``wanted``, ``obs_vectors`` = every (x, y) pair of the N-predator
    observation (``--obs-vectors``; decision "obs-vectors")."""
    if not wanted:
        return options
    return {**options, "obs_vectors": PredatorPreyEnv(n_predators=n).observation_vectors()}


def env_data(episodes: int, n: int, variant: str, prey: str):
    """(train, test, test truth): uniform-random predators, ``prey`` prey, seeds 0 / 1."""
    train, _ = collect_env_episodes(episodes, seed=0, n_predators=n, variant=variant,
                                    prey_policy=prey)
    return (train, *test_data(n, variant, prey))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--scale", type=float, default=1.0, help="multiplies episodes and steps")
    ap.add_argument("--sections", default="1234")
    ap.add_argument("--agents", default="3,6,15", help="N values for sections 3-4")
    ap.add_argument("--variants", default="linear,nonlinear", help="variants for section 3")
    ap.add_argument("--decomposer", type=json.loads, default={},
                    help='extra CASTConfig fields of sections 3-4, e.g. \'{"inv_restarts": 1}\'')
    ap.add_argument("--prey", default="random", choices=("random", "flee"),
                    help="prey policy of the env episodes of sections 3-5 (random: uniform, 5x "
                         "the catches of flee; flee: the env's default scripted prey)")
    ap.add_argument("--budget", default=None, metavar="EPISODES/TRANS/INV",
                    type=lambda v: tuple(int(x) for x in v.split("/")),
                    help="replace the section-3 plan's training episodes and Phi_trans/Phi_inv "
                         "updates for every N of --agents (before --scale), e.g. 40000/5000/1500")
    ap.add_argument("--seed", type=int, default=0, help="CASTModel seed of the section-3 rows "
                    "(the data seeds stay fixed)")
    ap.add_argument("--obs-vectors", action="store_true", help="section 3: log lengths of the "
                    "observation's 2-D vectors as extra inputs (CASTConfig.obs_vectors)")
    ap.add_argument("--trace", action="store_true", help="section 3 (fixed buffer): a row "
                    "after every interleaved fit too (Spearman vs fitting steps)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    s = args.scale
    print(f"torch threads: {args.threads}, scale {s}\n")

    if "1" in args.sections:
        print("## 1. Fit throughput (batch 512 trajectories of 25 steps)\n")
        print("| N | obs dim | Phi_trans traj/s | Phi_inv traj/s |\n|---|---|---|---|")
        for n in (3, 6, 15):
            tr, inv = fit_throughput(n)
            d = PredatorPreyEnv(n_predators=n).observation_space("predator_0").shape[0]
            print(f"| {n} | {d} | {tr:,.0f} | {inv:,.0f} |", flush=True)

    if "2" in args.sections:
        print("\n## 2. Synthetic nonlinear mixture (N=3, D=8, T=10, 3000 episodes, batch 128)\n")
        print("| updates (trans = inv) | CAST | CAST phi_f | CAST-L | mask AUROC |\n"
              "|---|---|---|---|---|")
        train, _ = synthetic_batch(3000, horizon=10, mixture=nonlinear_mixture, seed=0)
        test, truth = synthetic_batch(500, horizon=10, mixture=nonlinear_mixture, seed=1)
        model = CASTModel(CASTConfig(obs_dim=8, n_actions=5, n_agents=3))
        done = 0
        for target in (100, 250, 500, 1000, 2000):
            model.fit(train, trans_steps=target - done, inv_steps=target - done, batch_size=128)
            done = target
            cast, cast_f, cast_l, auroc, *_ = evaluate(model, test, truth)
            print(f"| {target} | {cast:.3f} | {cast_f:.3f} | {cast_l:.3f} | {auroc:.3f} |",
                  flush=True)

    if "3" in args.sections or "4" in args.sections:
        print(f"\n## 3. Random-policy Predator-Prey episodes, {args.prey} prey (held-out 500 "
              "episodes, batch 128)\n")
        print("| N | variant | train episodes | updates trans/inv | CAST | CAST phi_f "
              "| CAST-L | true r_tilde | mask AUROC | Phi_trans R^2 | CAST per agent (signed) "
              "| fit s |\n|---|---|---|---|---|---|---|---|---|---|---|---|")
        # Budgets per N: decision "decomposition-benchmark-plan".
        plan = {3: (14000, 8000, 3000, 20), 6: (80000, 10000, 3000, 100), 15: (2000, 1000, 500, 20)}
        stream_plan = {15: (450000, 4500, 2000, 50)}  # with --obs-vectors
        wanted = {int(n) for n in args.agents.split(",")}
        for n in plan:
            if n not in wanted:
                continue
            streamed = args.obs_vectors and n in stream_plan
            episodes, trans, inv, select_every = (stream_plan if streamed else plan)[n]
            if args.budget:
                episodes, trans, inv = args.budget
            episodes, trans, inv = int(episodes * s), int(trans * s), int(inv * s)
            for variant in args.variants.split(","):
                if streamed:
                    test, truth = test_data(n, variant, args.prey)
                else:
                    train, test, truth = env_data(episodes, n, variant, args.prey)
                ceiling = abs(spearman(truth.transformed, truth.individual, test.mask))
                if "3" in args.sections:
                    options = with_obs_vectors({"select_every": select_every,
                                                **args.decomposer}, n, args.obs_vectors)

                    def row(shown: str, updates: str, columns: tuple, secs: str) -> None:
                        cast, cast_f, cast_l, auroc, r2, agents = columns
                        print(f"| {n} | {variant} | {shown} | {updates} "
                              f"| {cast:.3f} | {cast_f:.3f} | {cast_l:.3f} | {ceiling:.3f} "
                              f"| {auroc:.3f} | {r2:.3f} | {agents} | {secs} |", flush=True)

                    if streamed:
                        *columns, secs = stream_fit_and_evaluate(
                            StreamSpec(n, variant, STREAM_CHUNK, args.prey), test,
                            truth, episodes, trans, inv, int(INV_EPISODES * s),
                            seed=args.seed, options=options)
                        shown = f"{episodes} + {int(INV_EPISODES * s)} (stream)"
                    else:
                        shown = str(episodes)
                        trace = (lambda t, i, cols: row(shown, f"{t}/{i}", cols, "")
                                 ) if args.trace else None
                        *columns, secs = fit_and_evaluate(
                            train, test, truth, trans, inv, seed=args.seed, options=options,
                            trace=trace)
                    row(shown, f"{trans}/{inv}", tuple(columns), f"{secs:.0f}")
                if n == 3 and variant == "nonlinear" and "4" in args.sections:
                    print("\n## 4. N=3 nonlinear: Spearman vs training episodes\n")
                    print("| episodes | CAST | CAST-L | mask AUROC | CAST per agent |\n"
                          "|---|---|---|---|---|")
                    for k in (3000, 7000):
                        k = int(k * s)
                        cast, _, cast_l, auroc, _, agents, _ = fit_and_evaluate(
                            train.select(np.arange(k)), test, truth, trans, inv,
                            options=args.decomposer)
                        print(f"| {k} | {cast:.3f} | {cast_l:.3f} | {auroc:.3f} | {agents} |",
                              flush=True)
                    print()

    if "5" in args.sections:
        print("\n## 5. STAS vs CAST, same data and budget (batch 128)\n")
        print("| data | updates | CAST | STAS | CAST traj/s | STAS traj/s | CAST/STAS |")
        print("|---|---|---|---|---|---|---|")
        data = []
        for mixture, g in (("identity", "identity"), ("nonlinear", nonlinear_mixture)):
            train, _ = synthetic_batch(3000, horizon=10, mixture=g, seed=0)
            test, truth = synthetic_batch(500, horizon=10, mixture=g, seed=1)
            data.append((f"synthetic {mixture}", train, test, truth, int(1000 * s)))
        for variant in ("linear", "nonlinear"):
            train, test, truth = env_data(int(7000 * s), 3, variant, args.prey)
            data.append((f"env N=3 {variant}", train, test, truth, int(2000 * s)))
        for name, train, test, truth, updates in data:
            c, st, tc, ts = stas_vs_cast(train, test, truth, updates)
            print(f"| {name} | {updates} | {c:.3f} | {st:.3f} | {tc:,.0f} | {ts:,.0f} "
                  f"| {tc / ts:.2f} |", flush=True)


if __name__ == "__main__":
    main()
