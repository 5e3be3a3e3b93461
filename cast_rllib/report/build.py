"""``build_report``: the experiment's figures and tables, written to a folder and logged as
artifacts (folder ``report/``) of the sweep's parent run in the same MLflow experiment (of a
new ``report`` run where the experiment has no parent run, e.g. a store from before them).

Files: ``learning_curves.png`` (Fig. 3), ``spearman.md`` + ``spearman.csv`` (Table A1),
``catch_share.md`` + ``.csv`` (the same layout, the live catch share), ``catches.md`` + ``.csv``
(the same layout, the evaluation's catches per episode, any method),
``causal_structure_N{n}.png`` (Fig. 4), ``ablation.png`` (Fig. A2, when the ablation methods
are present), ``summary.md`` (final returns, chosen signs, run counts) and ``index.html`` (all
of them on one self-contained page, with links to the runs in the MLflow UI). Missing data is
never a crash: tables mark it "—", the learning-curve figures keep only the variants and N
that have data. With ``horizon`` every file reads the runs as they stood at that many env
steps (:meth:`RunData.upto`), e.g. the 1M reading of runs trained to 2M; runs that stopped
earlier are left out (counted on the page and in ``summary.md``).
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

from cast_rllib.report.comparison import HEADER, comparison, table
from cast_rllib.report.data import (CATCH_SHARE, CATCHES, RETURN, SPEARMAN, STEPS, TIME, WALL,
                                    load_runs, select_runs)
from cast_rllib.report.figures import (ABLATION_METHODS, N_VALUES, VARIANTS, causal_figure,
                                       curves_figure, final_metric_table)
from cast_rllib.report.html import DEFAULT_UI_BASE, write_index
from cast_rllib.report.summaries import (LIVE_STEPS, at_horizon, choose_signs, final_return,
                                        mean_std_text, seed_stats, too_short_note)
from cast_rllib.tracking.parent import REPORT_DIR, find_sweep_parent, report_run

REPORT_KEYS = (RETURN, SPEARMAN, CATCH_SHARE, CATCHES, STEPS, TIME, WALL)  # histories read
# (metric, file name, title) of the tables of a metric's final value: the learned rewards' credit
# (how well each ranks the true individual rewards, Table A1, and how much of it lands on the
# catches), and what the policies do with it (catches per evaluation episode, any method)
FINAL_TABLES = ((SPEARMAN, "spearman", "Spearman's rank correlation with the true individual "
                 "reward"),
                (CATCH_SHARE, "catch_share", "Catch share: the share of a catching predator's "
                 "episode reward on its catch steps"),
                (CATCHES, "catches", "Catches per episode of the greedy evaluation"))
METHOD_ORDER = ("cast", "cast_l", "ca_t", "stas", "qmix", "coma", "sqddpg", "gt", "gt_trans",
                "gt_team", "gt_rank", "episodic")


def _ordered(methods: set[str]) -> list[str]:
    return [m for m in METHOD_ORDER if m in methods] + sorted(methods - set(METHOD_ORDER))


def _md_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def build_report(experiment: str, out_dir: str | Path, tracking_uri: str | None = None,
                 workdir: str | Path = ".", log_to_mlflow: bool = True,
                 ui_base: str = DEFAULT_UI_BASE,
                 horizon: int | None = None) -> dict[str, object]:
    from cast_rllib.envs import PredatorPreyEnv
    from cast_rllib.envs.physics import predator_prey_truth_mask

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    all_runs = load_runs(experiment, tracking_uri, workdir, keys=REPORT_KEYS)
    selection = select_runs(all_runs)
    finished, at = ((selection.runs, "") if horizon is None
                    else at_horizon(selection.runs, horizon))
    runs, signs = choose_signs(finished)
    methods = _ordered({r.method for r in runs})
    files = []

    if curves_figure(runs, methods, out / "learning_curves.png",
                     f"{experiment}: evaluation return (EMA over 10 points, mean ± std over "
                     "seeds)" + ("" if horizon is None else f" to {horizon:,} env steps")):
        files.append("learning_curves.png")
    ablation = [m for m in ABLATION_METHODS if m in methods]
    if len(ablation) >= 2 and any(m.startswith("gt") for m in ablation) and curves_figure(
            runs, ablation, out / "ablation.png", f"{experiment}: ablations (Fig. A2)"):
        files.append("ablation.png")

    comparison_rows = table(comparison(runs, methods))
    (out / "comparison.md").write_text(
        f"# Comparison ({experiment})\n\n"
        "Both summaries of each method's learning curves, mean ± std over seeds (the sign "
        "search applied): the final return (mean of the last 5 evaluations) and the mean "
        "return over the run (every evaluation), each method's rank on each (1 = best), the "
        "share of the episodic -> gt gap it closes, and its wall time per trial and env steps "
        "per second.\n\n" + _md_table(HEADER, comparison_rows))
    with open(out / "comparison.csv", "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(HEADER)
        writer.writerows(comparison_rows)
    files += ["comparison.md", "comparison.csv"]

    for key, name, title in FINAL_TABLES:
        header, rows = final_metric_table(runs, methods, key)
        (out / f"{name}.md").write_text(
            f"# {title} ({experiment})\n\n"
            f"Final value (mean over the last {LIVE_STEPS:,} env steps) of `{key}`, mean ± std "
            "over seeds, chosen sign; largest per column in bold; — = no data.\n\n"
            + _md_table(header, rows))
        with open(out / f"{name}.csv", "w", newline="") as fh:
            writer = csv.writer(fh)
            writer.writerow(header)
            writer.writerows([[c.replace("**", "") for c in r] for r in rows])
        files += [f"{name}.md", f"{name}.csv"]

    for n in sorted({r.n_predators for r in runs}):
        env = PredatorPreyEnv(n_predators=n)
        truth = predator_prey_truth_mask(env.spec)
        if causal_figure(runs, n, env.spec.predator_obs_labels(), truth,
                         out / f"causal_structure_N{n}.png"):
            files.append(f"causal_structure_N{n}.png")

    short = too_short_note(runs)
    note = " ".join(filter(None, (at, short)))
    (out / "summary.md").write_text(_summary(experiment, selection, runs, methods, signs, note))
    files.append("summary.md")
    client, experiment_id = _client(experiment, tracking_uri, workdir)
    # the run that holds the report (the sweep's parent), linked from the page
    holder, created = (report_run(client, experiment_id) if log_to_mlflow
                       else (find_sweep_parent(client, experiment_id), False))
    files.append(write_index(out, experiment, experiment_id, files, all_runs,
                             {r.run_id for r in runs}, ui_base, holder_run_id=holder,
                             note=note))  # shows all
    if log_to_mlflow:  # a reading at a horizon beside the full report, not over it
        folder = REPORT_DIR if horizon is None else f"{REPORT_DIR}/at_{horizon}"
        for name in files:
            client.log_artifact(holder, str(out / name), folder)
        if created:
            client.set_terminated(holder, "FINISHED")
    return {"out_dir": str(out), "files": files, "runs": len(all_runs),
            "runs_used": len(selection.runs), "unfinished": selection.unfinished,
            "duplicates": selection.duplicates, "report_run_id": holder,
            "too_short": bool(short), "horizon": horizon}


def _client(experiment: str, tracking_uri: str | None, workdir: str | Path):
    """An MLflow client of the store and the id of ``experiment`` (it exists: ``load_runs``
    has read it)."""
    from mlflow.tracking import MlflowClient

    from cast_rllib.tracking import TrackingStore

    client = MlflowClient(TrackingStore.resolve(tracking_uri, workdir).uri)
    return client, client.get_experiment_by_name(experiment).experiment_id


def _summary(experiment, selection, runs, methods, signs, note: str) -> str:
    header = ["method"] + [f"{v} N={n}" for v in VARIANTS for n in N_VALUES]
    rows = []
    for method in methods:
        row = [method]
        for v in VARIANTS:
            for n in N_VALUES:
                vals = [final_return(r) for r in runs
                        if r.method == method and r.variant == v and r.n_predators == n]
                vals = [x for x in vals if math.isfinite(x)]
                row.append(f"{mean_std_text(seed_stats(vals))} ({len(vals)})" if vals else "—")
        rows.append(row)
    sign_rows = [[m, str(n), v, str(s), str(sign)]
                 for (m, n, v, s), sign in sorted(signs.items(), key=lambda kv: str(kv[0]))]
    return (f"# Summary of {experiment}\n\n" + (f"**{note}**\n\n" if note else "") +
            f"Runs: {selection.describe()}; after the sign search: {len(runs)}.\n\n"
            "## Final evaluation return Q (mean of the last 5 evaluations; mean ± std over "
            "seeds, number of seeds)\n\n" + _md_table(header, rows) +
            "\n## Chosen signs (paper 2.4: the sign with the better final evaluation return)\n\n"
            + _md_table(["method", "N", "variant", "seed", "sign"], sign_rows))
