"""Single-run training loop behind ``cast-rllib train``: progress, checkpoints, resume."""

from __future__ import annotations

import json
import sys
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from cast_rllib.algorithms.metrics import causal_mask, flat_result
from cast_rllib.algorithms.registry import experiment_methods
from cast_rllib.tune.schema import AXES, SECTIONS, describe_differences

STATE_FILE = "cast_train_state.json"
RUN_IDENTITY = ("n_predators", "variant", "method", "sign", "seed")


@dataclass
class TrainArgs:
    """One training run: its axes and budget (``train``'s flags), the sweep sections it
    trains with (``--config`` / ``--set``: ``ppo``, ``redistribution``, ``baselines``,
    ``rllib``, ``env_config``), checkpoints, and optional MLflow tracking (``mlflow_uri``:
    one run in ``experiment``, named, tagged and logged like a sweep trial)."""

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
    ppo: dict[str, Any] = field(default_factory=dict)
    redistribution: dict[str, Any] = field(default_factory=dict)
    baselines: dict[str, Any] = field(default_factory=dict)
    rllib: dict[str, Any] = field(default_factory=dict)
    env_config: dict[str, Any] = field(default_factory=dict)
    config_source: str = "<flags>"  # the --config file and --set items, named by errors
    mlflow_uri: str | None = None
    experiment: str = "train"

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
        if self.mlflow_uri is not None:
            from cast_rllib.tracking import TrackingStore

            TrackingStore.resolve(self.mlflow_uri).check_writable()
        from cast_rllib.tune.train_config import check_train_run

        check_train_run(self.axes(), self.iterations, self.sections(), self.config_source)

    def axes(self) -> dict[str, Any]:
        """The run's axes, as a sweep trial's (method, n_predators, variant, seed, sign)."""
        return {k: getattr(self, k) for k in AXES}

    def sections(self) -> dict[str, dict[str, Any]]:
        """The sweep sections it trains with (ppo, redistribution, baselines, ...)."""
        return {k: getattr(self, k) for k in SECTIONS}

    def run_config(self) -> dict[str, Any]:
        """``{"trial": axes, "settings": ...}``: the run as a sweep trial's config."""
        return {"trial": self.axes(), "settings": {"iterations": self.iterations,
                                                   **self.sections()}}

    def run_identity(self) -> dict[str, Any]:
        """The flags and sections that define what a run trains (a resume must not change
        them)."""
        return {**{k: getattr(self, k) for k in RUN_IDENTITY}, **self.sections()}


def train(args: TrainArgs, stdout: TextIO | None = None, stderr: TextIO | None = None) -> dict:
    """Train ``args.iterations`` iterations in total (resuming counts the finished ones)."""
    stdout, stderr = stdout or sys.stdout, stderr or sys.stderr  # resolved at call time
    from ray.rllib.algorithms.algorithm import Algorithm

    from cast_rllib.ray_session import ensure_ray
    from cast_rllib.tune.trainable import build_trial_config

    ckpt_dir = Path(args.checkpoint_dir).resolve() if args.checkpoint_dir else None
    state_path = ckpt_dir / STATE_FILE if ckpt_dir else None
    trial_id = None
    if args.resume:
        if state_path is None or not state_path.exists():
            raise ValueError(f"--resume: no checkpoint found in {args.checkpoint_dir!r}")
        saved = json.loads(state_path.read_text())
        _check_same_run(saved["args"], args, ckpt_dir)
        build_trial_config(args.run_config())
        ensure_ray()  # before RLlib would start a Ray of its own (decision "local-ray-auth")
        algo = Algorithm.from_checkpoint(str(ckpt_dir / "checkpoint"))
        trial_id = saved.get("trial_id")
        print(f"resumed from {ckpt_dir} at iteration {algo.iteration}", file=stderr)
    else:
        if ckpt_dir is not None and (ckpt_dir / "checkpoint").exists():
            raise ValueError(f"{ckpt_dir} already holds a checkpoint: pass --resume or another "
                             "--checkpoint-dir")
        config = build_trial_config(args.run_config())
        ensure_ray()
        algo = config.build_algo()
    trial_id = trial_id or f"train_{uuid.uuid4().hex[:12]}"
    tracked = _open_run(args, trial_id) if args.mlflow_uri else None
    last: dict[str, Any] = {}
    start = time.perf_counter()
    status = "FAILED"
    try:
        while algo.iteration < args.iterations:
            last = flat_result(algo.train())
            _report(last, args.output, stdout)
            if tracked is not None:
                mask = causal_mask(algo, algo.iteration)
                tracked.log_result({**last, "training_iteration": algo.iteration,
                                    **({"artifacts/causal_mask": mask} if mask else {})},
                                   step=algo.iteration)
            if ckpt_dir and (algo.iteration % args.checkpoint_every == 0
                             or algo.iteration == args.iterations):
                _checkpoint(algo, ckpt_dir, args, trial_id)
        status = "FINISHED"
    except KeyboardInterrupt:
        status = "KILLED"
        if ckpt_dir:
            _checkpoint(algo, ckpt_dir, args, trial_id)
            print(f"interrupted: checkpoint at iteration {algo.iteration} in {ckpt_dir}",
                  file=stderr)
        raise
    finally:
        algo.stop()
        if tracked is not None:
            has_checkpoint = ckpt_dir is not None and (ckpt_dir / "checkpoint").exists()
            tracked.end(status, checkpoint=str(ckpt_dir / "checkpoint") if has_checkpoint
                        else None)
    summary = {"iterations": last.get("iteration"), "env_steps": last.get("env_steps"),
               "wall_seconds": round(time.perf_counter() - start, 1),
               "final_eval_return": last.get("eval/episode_return_mean"),
               "final_spearman": last.get("decomposition/spearman_individual"),
               "checkpoint_dir": str(ckpt_dir) if ckpt_dir else None,
               "mlflow_run_id": tracked.run_id if tracked is not None else None}
    if args.output == "text":
        print("done: " + ", ".join(f"{k}={v}" for k, v in summary.items()), file=stdout)
    return summary


def _check_same_run(saved: dict[str, Any], args: TrainArgs, ckpt_dir: Path) -> None:
    """Refuse a ``--resume`` whose flags or sections differ from the checkpoint's run."""
    diffs = []
    for key, value in args.run_identity().items():
        old = saved.get(key, {} if key in SECTIONS else None)  # sections: absent before
        if old == value:
            continue
        if key in SECTIONS:
            diffs += [f"{d} (checkpoint -> now)" for d in describe_differences(old, value,
                                                                               key + ".")]
        else:
            diffs.append(f"--{key.replace('_', '-')} {value!r} (checkpoint: {old!r})")
    if diffs:
        raise ValueError(f"--resume: the checkpoint in {ckpt_dir} trained another run; "
                         f"these flags / config keys differ: {', '.join(diffs)}")


def _open_run(args: TrainArgs, trial_id: str):
    """The run's MLflow run (found again by ``trial_id`` on ``--resume``)."""
    from mlflow.tracking import MlflowClient

    from cast_rllib.tracking import TrackedRun, TrackingStore
    from cast_rllib.tune.resolved import resolved_config

    store = TrackingStore.resolve(args.mlflow_uri)
    client = MlflowClient(store.uri)
    return TrackedRun.open(client, store.experiment_id(client, args.experiment),
                           trial_id=trial_id, axes=args.axes(),
                           resolved=resolved_config(args.run_config()),
                           tags={"config_source": args.config_source})


def _checkpoint(algo, ckpt_dir: Path, args: TrainArgs, trial_id: str) -> None:
    ckpt_dir.mkdir(parents=True, exist_ok=True)
    algo.save_to_path(str(ckpt_dir / "checkpoint"))
    tmp = ckpt_dir / (STATE_FILE + ".tmp")
    tmp.write_text(json.dumps({"args": vars(args), "iteration": algo.iteration,
                               "trial_id": trial_id}))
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
