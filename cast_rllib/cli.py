"""``cast-rllib`` command line: ``train`` (one PPO run with reward redistribution), ``demo``."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Sequence

import numpy as np


def _demo(args: argparse.Namespace) -> int:
    from cast_rllib.envs import PredatorPreyEnv

    env = PredatorPreyEnv(n_predators=args.n_predators, variant=args.variant, seed=args.seed)
    rng = np.random.default_rng(args.seed)
    returns, catches, steps = [], [], 0
    start = time.perf_counter()
    for _ in range(args.episodes):
        env.reset()
        n_catches = 0
        while env.agents:
            _, rew, _, _, info = env.step({a: int(rng.integers(5)) for a in env.agents})
            n_catches += sum(i["catches"] for i in info.values())
            steps += 1
        returns.append(next(iter(rew.values())))
        catches.append(n_catches)
    elapsed = time.perf_counter() - start
    summary = {
        "n_predators": args.n_predators, "variant": args.variant, "episodes": args.episodes,
        "episode_return_mean": float(np.mean(returns)),
        "episode_return_std": float(np.std(returns)),
        "catches_per_episode": float(np.mean(catches)), "env_steps_per_second": steps / elapsed,
    }
    if args.output == "json":
        print(json.dumps(summary))
    else:
        print(f"Predator-Prey N={args.n_predators} ({args.variant}), {args.episodes} episodes of "
              f"random predators vs flee prey:")
        print(f"  episodic return Q: {summary['episode_return_mean']:.2f} "
              f"+/- {summary['episode_return_std']:.2f}")
        print(f"  catches per episode: {summary['catches_per_episode']:.2f}")
        print(f"  env steps/s: {summary['env_steps_per_second']:,.0f}")
    return 0


def _json_object(text: str | None, flag: str) -> dict | None:
    """``--override`` JSON: an object, or a clear error naming the flag."""
    if not text:
        return None
    try:
        value = json.loads(text)
    except json.JSONDecodeError as err:
        raise ValueError(f"{flag}: not valid JSON ({err})") from None
    if not isinstance(value, dict):
        raise ValueError(f"{flag} must be a JSON object of sweep keys, got {text!r}")
    return value


def _train(args: argparse.Namespace) -> int:
    from cast_rllib.training import TrainArgs, train

    train(TrainArgs(n_predators=args.n_predators, variant=args.variant, method=args.method,
                    sign=args.sign, seed=args.seed, iterations=args.iterations,
                    checkpoint_dir=args.checkpoint_dir, checkpoint_every=args.checkpoint_every,
                    resume=args.resume, output=args.output))
    return 0


def _sweep(args: argparse.Namespace) -> int:
    from cast_rllib.tune import load_sweep, run_sweep

    sweep = load_sweep(args.config, _json_object(args.override, "--override"))
    summary = run_sweep(sweep, storage_path=args.storage, mlflow_uri=args.mlflow_uri,
                        address=args.address, resume=args.resume)
    print(json.dumps(summary))
    return 1 if summary["errors"] else 0


def _submit(args: argparse.Namespace) -> int:
    from cast_rllib.tune.submit import SubmitArgs, submit_sweep

    result = submit_sweep(SubmitArgs(
        config=args.config, address=args.address, mlflow_uri=args.mlflow_uri,
        storage=args.storage, override=_json_object(args.override, "--override"),
        resume=args.resume, wait=not args.no_wait))
    print(json.dumps(result))
    return 0 if result["status"] in ("SUCCEEDED", "PENDING", "RUNNING") else 1


def _report(args: argparse.Namespace) -> int:
    from cast_rllib.report import build_report

    summary = build_report(args.experiment, args.out, tracking_uri=args.mlflow_uri)
    print(json.dumps(summary))
    return 0


def build_parser() -> argparse.ArgumentParser:
    from cast_rllib.algorithms.registry import experiment_methods

    parser = argparse.ArgumentParser(prog="cast-rllib", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    tr = sub.add_parser("train", help="train the predators with a method (PPO + reward "
                        "decomposition, or a baseline)")
    tr.add_argument("--n-predators", type=int, default=3)
    tr.add_argument("--variant", choices=["linear", "nonlinear"], default="nonlinear")
    tr.add_argument("--method", choices=experiment_methods(), default="cast")
    tr.add_argument("--sign", type=int, choices=[1, -1], default=1)
    tr.add_argument("--seed", type=int, default=0)
    tr.add_argument("--iterations", type=int, default=200)
    tr.add_argument("--checkpoint-dir", default=None)
    tr.add_argument("--checkpoint-every", type=int, default=10)
    tr.add_argument("--resume", action="store_true", help="continue from --checkpoint-dir")
    tr.add_argument("--output", choices=["text", "json"], default="text",
                    help="json: one JSON object per iteration on stdout")
    tr.set_defaults(func=_train)
    sw = sub.add_parser("sweep", help="run a sweep YAML on Ray Tune, tracked in MLflow")
    sw.add_argument("config", help="e.g. tune_configs/smoke.yaml")
    sw.add_argument("--address", default=None, help="join an existing Ray cluster")
    sw.add_argument("--mlflow-uri", default=None,
                    help="tracking URI (default: sqlite file mlflow.db + mlartifacts/ here)")
    sw.add_argument("--storage", default="cast_runs", help="Tune storage (checkpoints)")
    sw.add_argument("--resume", action="store_true", help="finish an interrupted sweep")
    sw.add_argument("--override", default=None, help="JSON merged over the YAML's top level")
    sw.set_defaults(func=_sweep)
    sm = sub.add_parser("submit", help="run a sweep YAML on a Ray cluster as a Ray Job")
    sm.add_argument("config", help="e.g. tune_configs/smoke.yaml")
    sm.add_argument("--address", required=True,
                    help="the cluster's dashboard / Jobs API, e.g. http://127.0.0.1:8265")
    sm.add_argument("--mlflow-uri", default=None,
                    help="tracking server every node reaches (default: $MLFLOW_TRACKING_URI)")
    sm.add_argument("--storage", default="cast_runs",
                    help="Tune storage shared by all nodes (made absolute here)")
    sm.add_argument("--resume", action="store_true", help="finish an interrupted sweep")
    sm.add_argument("--override", default=None, help="JSON merged over the YAML's top level")
    sm.add_argument("--no-wait", action="store_true", help="submit and return the job id")
    sm.set_defaults(func=_submit)
    rp = sub.add_parser("report", help="figures and tables of an experiment from MLflow")
    rp.add_argument("--experiment", required=True)
    rp.add_argument("--out", required=True)
    rp.add_argument("--mlflow-uri", default=None)
    rp.set_defaults(func=_report)
    demo = sub.add_parser("demo", help="roll out random predators and print a summary")
    demo.add_argument("--n-predators", type=int, default=3)
    demo.add_argument("--variant", choices=["linear", "nonlinear"], default="nonlinear")
    demo.add_argument("--episodes", type=int, default=100)
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--output", choices=["text", "json"], default="text")
    demo.set_defaults(func=_demo)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ValueError as err:
        print(f"cast-rllib: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


HASH_SEED = "0"  # decision "hash-seed"


def entry() -> int:
    """The ``cast-rllib`` console script: :func:`main` under a fixed ``PYTHONHASHSEED``.

    RLlib batches the agents of an env in the iteration order of a set of agent ids, which
    depends on the process's string-hash seed; so the same seed gives the same run only under
    the same hash seed. Without one in the environment, the command re-executes itself with
    ``PYTHONHASHSEED=0`` (a local Ray it starts passes it on to its workers)."""
    if "PYTHONHASHSEED" not in os.environ:
        env = {**os.environ, "PYTHONHASHSEED": HASH_SEED}
        os.execve(sys.executable, [sys.executable, "-m", "cast_rllib.cli", *sys.argv[1:]], env)
    return main()


if __name__ == "__main__":
    sys.exit(entry())
