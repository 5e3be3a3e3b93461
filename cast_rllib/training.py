"""Single-run training loop behind ``cast-rllib train``: progress, checkpoints, resume."""

from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

from cast_rllib.algorithms.registry import build_config, experiment_methods

PROGRESS_KEYS = ("eval/episode_return_mean", "decomposition/spearman_individual",
                 "perf/env_steps_per_second")
STATE_FILE = "cast_train_state.json"
RUN_IDENTITY = ("n_predators", "variant", "method", "sign", "seed")


@dataclass
class TrainArgs:
    n_predators: int = 3
    variant: str = "nonlinear"
    method: str = "cast"
    sign: int = 1
    seed: int = 0
    iterations: int = 200
    checkpoint_dir: str | None = None
    checkpoint_every: int = 10
    resume: bool = False
    output: str = "text"  # "text" | "json"

    def __post_init__(self) -> None:
        """Refuse impossible flags here, before Ray starts or an iteration is spent."""
        from cast_rllib.envs import PredatorPreyConfig

        if self.method not in experiment_methods():
            raise ValueError(f"--method must be one of {experiment_methods()}, got "
                             f"{self.method!r}")
        for name in ("iterations", "checkpoint_every"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be a positive integer, "
                                 f"got {value!r}")
        PredatorPreyConfig.from_mapping({"n_predators": self.n_predators,
                                         "variant": self.variant})
        if self.sign not in (1, -1):
            raise ValueError(f"--sign must be +1 or -1, got {self.sign!r}")
        if self.checkpoint_dir is not None and Path(self.checkpoint_dir).exists() \
                and not Path(self.checkpoint_dir).is_dir():
            raise ValueError(f"--checkpoint-dir {self.checkpoint_dir!r} is a file, not a "
                             "folder")
        if self.resume and self.checkpoint_dir is None:
            raise ValueError("--resume needs --checkpoint-dir (the run to continue)")

    def run_identity(self) -> dict[str, Any]:
        """The flags that define what a run trains (a resume must not change them)."""
        return {k: getattr(self, k) for k in RUN_IDENTITY}


def flat_result(result: dict[str, Any]) -> dict[str, Any]:
    """The flat metric keys plus iteration counters (JSON-safe: NaN -> null)."""
    out: dict[str, Any] = {"iteration": result.get("training_iteration"),
                           "env_steps": result.get("num_env_steps_sampled_lifetime")}
    for key, value in result.items():
        if isinstance(key, str) and key.split("/", 1)[0] in ("eval", "train", "decomposition",
                                                             "perf"):
            out[key] = None if isinstance(value, float) and math.isnan(value) else value
    return out


def train(args: TrainArgs, stdout: TextIO | None = None, stderr: TextIO | None = None) -> dict:
    """Train ``args.iterations`` iterations in total (resuming counts the finished ones)."""
    stdout, stderr = stdout or sys.stdout, stderr or sys.stderr  # resolved at call time
    from ray.rllib.algorithms.algorithm import Algorithm

    from cast_rllib.ray_session import ensure_ray

    ckpt_dir = Path(args.checkpoint_dir).resolve() if args.checkpoint_dir else None
    state_path = ckpt_dir / STATE_FILE if ckpt_dir else None
    if args.resume:
        if state_path is None or not state_path.exists():
            raise ValueError(f"--resume: no checkpoint found in {args.checkpoint_dir!r}")
        saved = json.loads(state_path.read_text())
        changed = {k: (saved["args"].get(k), v) for k, v in args.run_identity().items()
                   if saved["args"].get(k) != v}
        if changed:
            diff = ", ".join(f"--{k.replace('_', '-')} {new!r} (checkpoint: {old!r})"
                             for k, (old, new) in changed.items())
            raise ValueError(f"--resume: the checkpoint in {ckpt_dir} trained another run; "
                             f"these flags differ: {diff}")
        build_config(args.n_predators, args.variant, args.method, args.sign, args.seed)
        ensure_ray()  # before RLlib would start a Ray of its own (decision "local-ray-auth")
        algo = Algorithm.from_checkpoint(str(ckpt_dir / "checkpoint"))
        print(f"resumed from {ckpt_dir} at iteration {algo.iteration}", file=stderr)
    else:
        if ckpt_dir is not None and (ckpt_dir / "checkpoint").exists():
            raise ValueError(f"{ckpt_dir} already holds a checkpoint: pass --resume or another "
                             "--checkpoint-dir")
        config = build_config(args.n_predators, args.variant, args.method, args.sign,
                              args.seed)
        ensure_ray()
        algo = config.build_algo()
    last: dict[str, Any] = {}
    start = time.perf_counter()
    try:
        while algo.iteration < args.iterations:
            last = flat_result(algo.train())
            _report(last, args.output, stdout)
            if ckpt_dir and (algo.iteration % args.checkpoint_every == 0
                             or algo.iteration == args.iterations):
                _checkpoint(algo, ckpt_dir, args)
    except KeyboardInterrupt:
        if ckpt_dir:
            _checkpoint(algo, ckpt_dir, args)
            print(f"interrupted: checkpoint at iteration {algo.iteration} in {ckpt_dir}",
                  file=stderr)
        raise
    finally:
        algo.stop()
    summary = {"iterations": last.get("iteration"), "env_steps": last.get("env_steps"),
               "wall_seconds": round(time.perf_counter() - start, 1),
               "final_eval_return": last.get("eval/episode_return_mean"),
               "final_spearman": last.get("decomposition/spearman_individual"),
               "checkpoint_dir": str(ckpt_dir) if ckpt_dir else None}
    if args.output == "text":
        print("done: " + ", ".join(f"{k}={v}" for k, v in summary.items()), file=stdout)
    return summary


def _checkpoint(algo, ckpt_dir: Path, args: TrainArgs) -> None:
    ckpt_dir.mkdir(parents=True, exist_ok=True)
    algo.save_to_path(str(ckpt_dir / "checkpoint"))
    tmp = ckpt_dir / (STATE_FILE + ".tmp")
    tmp.write_text(json.dumps({"args": vars(args), "iteration": algo.iteration}))
    tmp.replace(ckpt_dir / STATE_FILE)  # atomic: a kill never leaves a half-written marker


def _report(row: dict[str, Any], output: str, stdout: TextIO) -> None:
    if output == "json":
        print(json.dumps(row), file=stdout, flush=True)
        return
    fmt = lambda v, spec: "n/a" if v is None else format(v, spec)  # noqa: E731
    print(f"iter {row['iteration']:4d}  env steps {row['env_steps']:>8}  "
          f"eval return {fmt(row.get('eval/episode_return_mean'), '8.2f')}  "
          f"spearman {fmt(row.get('decomposition/spearman_individual'), '6.3f')}  "
          f"steps/s {fmt(row.get('perf/env_steps_per_second'), '6.0f')}", file=stdout, flush=True)
