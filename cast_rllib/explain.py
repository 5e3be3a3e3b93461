"""``cast-rllib explain``: what a trained reward model says about its policy's episodes.

Given an RLlib checkpoint of a learned-reward run (``cast``, its ablations ``cast_l`` /
``ca_t``, or ``stas``; from ``cast-rllib train`` or a sweep trial), roll the trained policy out
greedily on the checkpoint's own env runner and write, per episode, a heatmap of each agent's
redistributed reward over time (the reward PPO learns from, ``policy_rewards``: ``sign *
redistribute`` through the run's ``reward_map``, exactly as the learner connector computes it)
beside the true individual rewards when the env reports them (evaluation only), the causal
structure (the soft mask ``C = sigmoid(phi_cau)`` per agent x named observation dim with the
true reward dims outlined, Eq. 3 / A42, Fig. 4; the hard mask as a CSV table), the per-step
credits as JSON and CSV, and the catch credit (on catch steps, the catching predator's credit
as a z-score of its own and the share of its episode credit on its catches; evaluation only).
The files can be logged to the run's MLflow run.

An env names its observation dims with ``observation_names() -> list[str]`` and (optionally)
declares the dims its reward is computed from with ``reward_dimensions() -> bool [N, D]``
(found on the env the registry builds, or on its ``par_env``); without names, dims are shown
by index.
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

ALGORITHM_FILES = ("class_and_ctor_args.pkl", "metadata.json")  # an algorithm dir (save_to_path)
TRIAL_RESULT = "result.json"  # a Tune trial dir's results (their "trial_id" finds its run)


@dataclass
class Explanation:
    """What :func:`explain` computed on ``B`` episodes of ``T`` steps and ``N`` agents."""

    method: str
    agent_ids: list[str]
    batch: Any  # the episodes' TrajectoryBatch (observations, actions, Q): the model's input
    credits: np.ndarray  # [B, T, N] the redistributed reward (0 past an episode's end)
    lengths: np.ndarray  # [B]
    episode_return: np.ndarray  # [B] the episodic return Q the env paid
    true_individual: np.ndarray | None  # [B, T, N] the env's individual rewards (evaluation)
    catches: np.ndarray | None  # [B, T, N]
    soft_mask: np.ndarray | None  # [N, D] C = sigmoid(phi_cau); None for STAS
    hard_mask: np.ndarray | None  # [N, D] C with entries under the threshold set to 0 (A42)
    obs_names: list[str]
    reward_dims: np.ndarray | None  # [N, D] bool: the env's true reward dims, when it says


def algorithm_dir(checkpoint: str | Path) -> Path:
    """The RLlib algorithm checkpoint under ``checkpoint``: a ``train --checkpoint-dir``
    (its ``checkpoint/``), a sweep trial's ``checkpoint_00000k`` or an algorithm dir itself."""
    path = Path(checkpoint).expanduser().resolve()
    for candidate in (path, path / "checkpoint"):
        if candidate.is_dir() and any((candidate / f).exists() for f in ALGORITHM_FILES):
            return candidate
    raise ValueError(f"explain: {checkpoint} is not an RLlib checkpoint (no {ALGORITHM_FILES[0]}"
                     " there or in its checkpoint/ folder): pass a `train --checkpoint-dir` or "
                     "a sweep trial's checkpoint_00000k folder")


def trial_id_of(checkpoint: str | Path) -> str | None:
    """The run's trial id: from a ``train --checkpoint-dir``'s state file, or from a sweep
    trial dir's result.json (the MLflow run carries it as its ``trial_id`` tag)."""
    from cast_rllib.training import STATE_FILE

    path = Path(checkpoint).resolve()
    for folder in (path, *path.parents):
        if (folder / STATE_FILE).exists():
            return json.loads((folder / STATE_FILE).read_text()).get("trial_id")
        if (folder / TRIAL_RESULT).exists():
            for line in (folder / TRIAL_RESULT).read_text().splitlines():
                if line.strip():
                    return json.loads(line).get("trial_id")
            return None
    return None


def load_algorithm(checkpoint: str | Path):
    """The trained Algorithm of ``checkpoint``, restored on the project's local Ray."""
    from ray.rllib.algorithms.algorithm import Algorithm

    from cast_rllib.envs import register
    from cast_rllib.ray_session import ensure_ray

    path = algorithm_dir(checkpoint)
    register()  # the project's env name, in this process (a user's env: register it first)
    ensure_ray()
    return Algorithm.from_checkpoint(str(path))


def _env_hooks(algo) -> tuple[list[str] | None, np.ndarray | None]:
    """The env's ``observation_names()`` and ``reward_dimensions()``, where it has them."""
    from ray.tune.registry import ENV_CREATOR, _global_registry

    env = _global_registry.get(ENV_CREATOR, algo.config.env)(algo.config.env_config)
    try:
        targets = [env, getattr(env, "par_env", None)]
        names = next((t.observation_names() for t in targets
                      if hasattr(t, "observation_names")), None)
        dims = next((np.asarray(t.reward_dimensions(), dtype=bool) for t in targets
                     if hasattr(t, "reward_dimensions")), None)
        return (list(names) if names is not None else None), dims
    finally:
        if hasattr(env, "close"):
            env.close()


def redistribution_of(algo):
    """The learner's reward-redistribution connector piece, with a fitted learned model."""
    piece = getattr(algo.learner_group._learner, "reward_redistribution", None)
    if piece is None or piece.decomposer is None:
        method = getattr(getattr(piece, "cfg", None), "method", None)
        raise ValueError(f"explain: this checkpoint has no learned reward model (method "
                         f"{method!r}); explain needs cast, cast_l, ca_t or stas")
    if not piece.n_fits:
        raise ValueError("explain: the reward model of this checkpoint was never fitted (the "
                         "run stopped before its first fit)")
    return piece


def explain(algo, episodes: int) -> Explanation:
    """Roll the trained policy out greedily for ``episodes`` complete episodes and compute
    the credits the learner connector would give them (``policy_rewards``: ``sign *
    redistribute`` through the run's ``reward_map`` at its last iteration's weight)."""
    from cast_rllib.connectors.episodes import episodes_to_arrays

    if episodes < 1:
        raise ValueError(f"explain: --episodes must be >= 1, got {episodes}")
    piece = redistribution_of(algo)
    sampled = algo.env_runner.sample(num_episodes=episodes, explore=False)
    arrays = episodes_to_arrays(sampled[:episodes], piece.agent_ids)
    model = piece.decomposer
    credits = piece.policy_rewards(arrays.batch)
    names, dims = _env_hooks(algo)
    d = arrays.batch.obs_dim
    if names is None or len(names) != d:
        names = [f"obs[{i}]" for i in range(d)]
    has_mask = getattr(model, "learns_causal_mask", False)
    truth = arrays.infos["individual_reward"]
    catches = arrays.infos["catches"]
    return Explanation(
        method=piece.cfg.method, agent_ids=list(arrays.agent_ids), batch=arrays.batch,
        credits=credits,
        lengths=arrays.lengths, episode_return=np.asarray(arrays.batch.episode_return),
        true_individual=None if np.isnan(truth).all() else truth,
        catches=None if np.isnan(catches).all() else catches,
        soft_mask=model.causal_mask(hard=False) if has_mask else None,
        hard_mask=model.causal_mask(hard=True) if has_mask else None,
        obs_names=names, reward_dims=dims if dims is not None and dims.shape == (
            arrays.batch.n_agents, d) else None)


def write_explanation(expl: Explanation, out: str | Path) -> list[Path]:
    """The figures, tables and credits of ``expl`` under ``out``; the paths written."""
    from cast_rllib.report.figures import credits_figure, mask_figure

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    files: list[Path] = []
    for b, length in enumerate(expl.lengths):
        t = int(length)
        path = out / f"episode_{b}.png"
        credits_figure(expl.credits[b, :t], _part(expl.true_individual, b, t),
                       _part(expl.catches, b, t), expl.agent_ids,
                       float(expl.episode_return[b]), path, f"{expl.method}, episode {b}")
        files.append(path)
    if expl.soft_mask is not None:
        files.append(out / "causal_structure.png")
        mask_figure(expl.soft_mask, expl.obs_names, expl.reward_dims, files[-1],
                    f"{expl.method}: learned causal mask C (soft)")
        files.append(out / "hard_mask.csv")
        with files[-1].open("w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(["agent", *expl.obs_names])
            for aid, row in zip(expl.agent_ids, expl.hard_mask):
                writer.writerow([aid, *(f"{v:.4f}" for v in row)])
    files += _write_credits(expl, out)
    if expl.catches is not None:
        files.append(_write_catch_credit(expl, out))
    return files


def catch_credit_of(expl: Explanation) -> dict[str, Any]:
    """The credit the episodes' catches get (``decomposition.metrics.catch_credit``, the
    metric the training logs live; evaluation only): over all episodes, and per agent."""
    from cast_rllib.decomposition.metrics import catch_credit

    mask = expl.batch.mask
    z, share = catch_credit(expl.credits, expl.catches, mask)
    agents = {}
    for j, aid in enumerate(expl.agent_ids):
        only = np.zeros_like(expl.catches)
        only[..., j] = expl.catches[..., j]
        agents[aid] = dict(zip(("z", "share"), catch_credit(expl.credits, only, mask)))
    steps = int(((np.nan_to_num(expl.catches) > 0) & mask[..., None]).sum())
    return {"catch_steps": steps, "z": z, "share": share, "per_agent": agents}


def _write_catch_credit(expl: Explanation, out: Path) -> Path:
    doc = catch_credit_of(expl)
    clean = json.loads(json.dumps(doc), parse_constant=lambda _: None)  # NaN -> null
    path = out / "catch_credit.json"
    path.write_text(json.dumps(clean, indent=1))
    return path


def _part(values: np.ndarray | None, b: int, t: int) -> np.ndarray | None:
    return None if values is None else values[b, :t]


def _write_credits(expl: Explanation, out: Path) -> list[Path]:
    """credits.json (arrays per episode) and credits.csv (one row per agent-step)."""
    episodes: list[dict[str, Any]] = []
    rows = []
    for b, length in enumerate(expl.lengths):
        t = int(length)
        entry = {"episode": b, "length": t, "episode_return": float(expl.episode_return[b]),
                 "credits": expl.credits[b, :t].tolist()}
        for key, values in (("true_individual", expl.true_individual),
                            ("catches", expl.catches)):
            if values is not None:
                entry[key] = values[b, :t].tolist()
        episodes.append(entry)
        for step in range(t):
            for j, aid in enumerate(expl.agent_ids):
                rows.append([b, step, aid, f"{expl.credits[b, step, j]:.6g}",
                             *(("" if v is None else f"{v[b, step, j]:.6g}")
                               for v in (expl.true_individual, expl.catches)),
                             f"{expl.episode_return[b]:.6g}"])
    doc = {"method": expl.method, "agent_ids": expl.agent_ids, "obs_names": expl.obs_names,
           "episodes": episodes,
           "soft_mask": None if expl.soft_mask is None else expl.soft_mask.tolist(),
           "hard_mask": None if expl.hard_mask is None else expl.hard_mask.tolist()}
    json_path, csv_path = out / "credits.json", out / "credits.csv"
    json_path.write_text(json.dumps(doc))
    with csv_path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["episode", "t", "agent", "credit", "true_individual", "catches",
                         "episode_return"])
        writer.writerows(rows)
    return [json_path, csv_path]


def find_run_id(tracking_uri: str, checkpoint: str | Path) -> str | None:
    """The MLflow run of a checkpoint's run (by its ``trial_id`` tag), if any."""
    from mlflow.tracking import MlflowClient

    from cast_rllib.tracking import find_trial_runs

    trial_id = trial_id_of(checkpoint)
    if trial_id is None:
        return None
    client = MlflowClient(tracking_uri)
    runs = find_trial_runs(client, [e.experiment_id for e in client.search_experiments()],
                           trial_id)
    return runs[0].info.run_id if runs else None


def log_explanation(tracking_uri: str, run_id: str, files: list[Path]) -> None:
    """Log ``files`` as artifacts under ``explain/`` of MLflow run ``run_id``."""
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri)
    client.get_run(run_id)  # a clear MLflow error if the run does not exist
    for path in files:
        client.log_artifact(run_id, str(path), artifact_path="explain")


def run_explain(checkpoint: str | Path, episodes: int, out: str | Path,
                tracking_uri: str | None = None, run_id: str | None = None) -> dict[str, Any]:
    """``cast-rllib explain``: :func:`explain` and :func:`write_explanation`, then (with
    ``tracking_uri``) log the files to ``run_id`` or the checkpoint's own run. Inputs are
    checked before Ray starts."""
    from cast_rllib.tracking import TrackingStore

    algorithm_dir(checkpoint)
    if episodes < 1:
        raise ValueError(f"explain: --episodes must be >= 1, got {episodes}")
    if run_id is not None and tracking_uri is None:
        raise ValueError("explain: --run-id needs --mlflow-uri")
    if tracking_uri is not None:
        store = TrackingStore.resolve(tracking_uri)
        store.check_reachable()
        run_id = run_id or find_run_id(store.uri, checkpoint)
        if run_id is None:
            raise ValueError(f"explain: no MLflow run in {tracking_uri} holds this checkpoint's "
                             "trial id: pass --run-id")
    algo = load_algorithm(checkpoint)
    try:
        expl = explain(algo, episodes)
    finally:
        algo.stop()
    files = write_explanation(expl, out)
    if tracking_uri is not None:
        log_explanation(store.uri, run_id, files)
    credit = catch_credit_of(expl) if expl.catches is not None else None
    return {"method": expl.method, "episodes": int(len(expl.lengths)), "out": str(out),
            "files": [p.name for p in files], "mlflow_run_id": run_id,
            "catch_credit": None if credit is None else {
                k: (None if isinstance(credit[k], float) and np.isnan(credit[k]) else credit[k])
                for k in ("catch_steps", "z", "share")}}
