"""``cast-rllib`` command line: ``train`` (one run), ``sweep`` / ``submit`` (a sweep YAML on
Ray Tune, locally or as a Ray Job), ``report`` (figures and tables from MLflow), ``explain``
(a trained reward model's credits and causal mask on its policy's episodes), ``demo``."""

from __future__ import annotations

import argparse
import json
import math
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
    from cast_rllib.tune.train_config import load_train_sections

    sections, source = load_train_sections(args.config, args.set or ())
    train(TrainArgs(n_predators=args.n_predators, variant=args.variant, method=args.method,
                    sign=args.sign, seed=args.seed, iterations=args.iterations,
                    checkpoint_dir=args.checkpoint_dir, checkpoint_every=args.checkpoint_every,
                    resume=args.resume, output=args.output, **sections, config_source=source,
                    mlflow_uri=args.mlflow_uri, experiment=args.experiment))
    return 0


def _sweep(args: argparse.Namespace) -> int:
    from cast_rllib.tune import load_sweep, run_sweep

    sweep = load_sweep(args.config, _json_object(args.override, "--override"), args.set or ())
    if args.skip_done:
        from cast_rllib.report.results import finished_trials, load_results

        total = len(sweep.trials())
        sweep = sweep.without(finished_trials(load_results(*args.skip_done), sweep.iterations))
        left = len(sweep.trials())
        print(f"--skip-done: {total - left} of {total} trials finished in "
              f"{' '.join(args.skip_done)}", file=sys.stderr)
        if not left:
            print(json.dumps({"experiment": sweep.name, "trials": 0, "errors": [],
                              "unfinished": []}))
            return 0
    summary = run_sweep(sweep, storage_path=args.storage, mlflow_uri=args.mlflow_uri,
                        address=args.address, resume=args.resume)
    print(json.dumps(summary))
    if summary["unfinished"]:
        print(f"cast-rllib: sweep interrupted: {len(summary['unfinished'])} of "
              f"{summary['trials']} trials unfinished; finish them with --resume "
              f"(storage {summary['storage']})", file=sys.stderr)
        return 130
    return 1 if summary["errors"] else 0


def _submit(args: argparse.Namespace) -> int:
    from cast_rllib.tune.submit import SubmitArgs, submit_sweep

    result = submit_sweep(SubmitArgs(
        config=args.config, address=args.address, mlflow_uri=args.mlflow_uri,
        storage=args.storage, override=_json_object(args.override, "--override"),
        sets=tuple(args.set or ()), resume=args.resume, wait=not args.no_wait))
    print(json.dumps(result))
    return 0 if result["status"] in ("SUCCEEDED", "PENDING", "RUNNING") else 1


def _report(args: argparse.Namespace) -> int:
    from cast_rllib.report import build_report

    if args.results:  # committed results: into the store first, as a sweep of their own
        from cast_rllib.report.results import import_results, load_results

        import_results(load_results(*args.results), args.experiment, args.mlflow_uri)
    if args.export:  # the finished trials' histories, to commit (report.results)
        from cast_rllib.report.data import load_runs, select_runs
        from cast_rllib.report.results import export_merged

        runs = select_runs(load_runs(args.experiment, args.mlflow_uri, keys=None)).runs
        path, kept = export_merged(runs, args.export, source=args.experiment)
        print(f"wrote {len(runs)} finished runs of this store and {kept} kept from the file "
              f"to {path}", file=sys.stderr)
    summary = build_report(args.experiment, args.out, tracking_uri=args.mlflow_uri,
                           ui_base=args.ui_base, horizon=args.horizon)
    print(json.dumps(summary))
    return 0


def _explain(args: argparse.Namespace) -> int:
    from cast_rllib.explain import run_explain

    print(json.dumps(run_explain(args.checkpoint, args.episodes, args.out,
                                 tracking_uri=args.mlflow_uri, run_id=args.run_id)))
    return 0


def _add_train(sub) -> None:
    from cast_rllib.algorithms.registry import experiment_methods

    tr = sub.add_parser("train", help="train the predators with a method (PPO + reward "
                        "decomposition, or a baseline)",
                        description="One training run. --config/--set give the sections of a "
                        "sweep YAML (ppo, redistribution, baselines, rllib, env_config); the "
                        "run's axes and budget are the flags (env_config may not set "
                        "n_predators/variant/seed: an error names the flag to use).")
    tr.add_argument("--n-predators", type=int, default=3, help="number of predators N "
                    "(default 3; the paper: 3, 6, 15)")
    tr.add_argument("--variant", choices=["linear", "nonlinear"], default="nonlinear",
                    help="team reward: sum of the individual rewards, or the paper's "
                    "nonlinear transform (default nonlinear)")
    tr.add_argument("--method", choices=experiment_methods(), default="cast",
                    help="reward decomposition under PPO, or a team baseline (default cast)")
    tr.add_argument("--sign", type=int, choices=[1, -1], default=1,
                    help="sign of a learned reward (paper 2.4: try both; +1 for the others)")
    tr.add_argument("--seed", type=int, default=0, help="seed of env, torch/RLlib and the "
                    "reward model (default 0)")
    tr.add_argument("--iterations", type=int, default=200,
                    help="training iterations in total, resumed ones included (2000 env "
                    "steps each by default; default 200)")
    tr.add_argument("--checkpoint-dir", default=None,
                    help="save checkpoints here (every --checkpoint-every, at the end, on "
                    "Ctrl-C)")
    tr.add_argument("--checkpoint-every", type=int, default=10,
                    help="iterations between checkpoints (default 10)")
    tr.add_argument("--resume", action="store_true", help="continue from --checkpoint-dir "
                    "(refused if the flags or config differ from the checkpoint's run)")
    tr.add_argument("--output", choices=["text", "json"], default="text",
                    help="json: one JSON object per iteration on stdout")
    tr.add_argument("--config", default=None, metavar="FILE.yaml",
                    help="YAML with any of the sweep sections ppo, redistribution, baselines, "
                    "rllib, env_config (validated like a sweep)")
    tr.add_argument("--set", action="append", default=None, metavar="SECTION.KEY=VALUE",
                    help="override one key over --config, repeatable, VALUE as JSON or YAML "
                    "(e.g. redistribution.fit_every=5, ppo.hidden=[128,128])")
    tr.add_argument("--mlflow-uri", default=None,
                    help="track the run in MLflow like a sweep trial (sqlite:////abs/mlflow.db "
                    "or http://HOST:PORT; default: no tracking)")
    tr.add_argument("--experiment", default="train",
                    help="MLflow experiment of the run with --mlflow-uri (default train)")
    tr.set_defaults(func=_train)


def _add_sweep_source(parser: argparse.ArgumentParser) -> None:
    """The sweep YAML, its overrides and resume flag (``sweep`` and ``submit``)."""
    parser.add_argument("config", help="sweep YAML, e.g. tune_configs/smoke.yaml")
    parser.add_argument("--resume", action="store_true", help="finish an interrupted sweep")
    parser.add_argument("--set", action="append", default=None, metavar="KEY.PATH=VALUE",
                        help="override one key of the YAML, repeatable, VALUE as JSON or YAML "
                        "(e.g. --set iterations=50 --set grid.seed=[0,1] --set "
                        "redistribution.fit_every=5); the same language as train's --set")
    parser.add_argument("--override", default=None,
                        help="the JSON form: an object merged over the YAML's top level "
                        "(before any --set)")


def _add_sweep(sub) -> None:
    sw = sub.add_parser("sweep", help="run a sweep YAML on Ray Tune, tracked in MLflow")
    _add_sweep_source(sw)
    sw.add_argument("--address", default=None, help="join an existing Ray cluster "
                    "(default: a local Ray sized to this machine)")
    sw.add_argument("--mlflow-uri", default=None,
                    help="tracking URI (default: sqlite file mlflow.db + mlartifacts/ here)")
    sw.add_argument("--storage", default="cast_runs", help="Tune storage (checkpoints; "
                    "default cast_runs)")
    sw.add_argument("--skip-done", nargs="+", default=None, metavar="FILE.json.gz",
                    help="leave out the trials that finished (all --iterations) in these "
                    "committed results (report --export): a sweep that spans machines "
                    "runs only the rest")
    sw.set_defaults(func=_sweep)


def _add_submit(sub) -> None:
    sm = sub.add_parser("submit", help="run a sweep YAML on a Ray cluster as a Ray Job")
    _add_sweep_source(sm)
    sm.add_argument("--address", required=True,
                    help="the cluster's dashboard / Jobs API, e.g. http://127.0.0.1:8265")
    sm.add_argument("--mlflow-uri", default=None,
                    help="tracking server every node reaches (default: $MLFLOW_TRACKING_URI)")
    sm.add_argument("--storage", default="cast_runs",
                    help="Tune storage shared by all nodes (made absolute here)")
    sm.add_argument("--no-wait", action="store_true", help="submit and return the job id")
    sm.set_defaults(func=_submit)


def _env_steps(text: str) -> int:
    """A positive count of env steps (``1000000``, ``1_000_000`` or ``1e6``)."""
    try:
        value = float(text.replace("_", ""))
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value >= 1 and value == int(value)):
        raise argparse.ArgumentTypeError(f"not a positive whole number of env steps: {text!r}")
    return int(value)


def _add_report(sub) -> None:
    rp = sub.add_parser("report", help="figures and tables of an experiment from MLflow")
    rp.add_argument("--experiment", required=True, help="MLflow experiment (the sweep's name)")
    rp.add_argument("--out", required=True, help="folder for the report's files")
    rp.add_argument("--mlflow-uri", default=None,
                    help="tracking URI (default: sqlite file mlflow.db + mlartifacts/ here)")
    rp.add_argument("--results", nargs="+", default=None, metavar="FILE.json.gz",
                    help="committed results (benchmarks/learning.py --export) to import into "
                    "the store as experiment --experiment first, e.g. to rebuild a figure on "
                    "another machine; FILE.json.gz:cast,gt takes those methods' runs only")
    rp.add_argument("--export", default=None, metavar="FILE.json.gz",
                    help="also write the experiment's finished trials' metric histories to "
                    "this file (to commit; --results rebuilds the report from it anywhere)")
    rp.add_argument("--horizon", type=_env_steps, default=None, metavar="ENV_STEPS",
                    help="read every run as it stood at this many env steps (e.g. 1000000 "
                    "over runs trained to 2M), leaving out the runs that stopped earlier; "
                    "default: each run to its end")
    rp.add_argument("--ui-base", default="http://127.0.0.1:5000",
                    help="MLflow UI address that index.html links runs to (default "
                    "http://127.0.0.1:5000, where `mlflow ui` serves)")
    rp.set_defaults(func=_report)


def _add_explain(sub) -> None:
    ex = sub.add_parser("explain", help="a trained reward model's credits and causal mask on "
                        "the trained policy's episodes (figures, CSV/JSON)")
    ex.add_argument("checkpoint", help="a `train --checkpoint-dir` or a sweep trial's "
                    "checkpoint_00000k folder (method cast, cast_l, ca_t or stas)")
    ex.add_argument("--episodes", type=int, default=5,
                    help="greedy episodes of the trained policy to explain (default 5)")
    ex.add_argument("--out", required=True, help="folder for the figures and credit files")
    ex.add_argument("--mlflow-uri", default=None,
                    help="also log the files (under explain/) to the checkpoint's MLflow run "
                    "in this store")
    ex.add_argument("--run-id", default=None,
                    help="the MLflow run to log to (default: found by the checkpoint's trial "
                    "id)")
    ex.set_defaults(func=_explain)


def _add_demo(sub) -> None:
    demo = sub.add_parser("demo", help="roll out random predators and print a summary")
    demo.add_argument("--n-predators", type=int, default=3, help="number of predators")
    demo.add_argument("--variant", choices=["linear", "nonlinear"], default="nonlinear",
                      help="team reward variant")
    demo.add_argument("--episodes", type=int, default=100, help="episodes to roll out")
    demo.add_argument("--seed", type=int, default=0, help="seed of env and random actions")
    demo.add_argument("--output", choices=["text", "json"], default="text",
                      help="json: one JSON object with the summary")
    demo.set_defaults(func=_demo)


# one function per subcommand, each adding its parser (a new subcommand: one more entry)
SUBCOMMANDS = [_add_train, _add_sweep, _add_submit, _add_report, _add_explain, _add_demo]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="cast-rllib", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True, help="the subcommand")
    for add in SUBCOMMANDS:
        add(sub)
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
