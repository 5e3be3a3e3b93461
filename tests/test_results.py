"""Learning-curve summaries and the committed results files they are rebuilt from."""

from __future__ import annotations

import gzip
import json
import math

import numpy as np
import pytest

from cast_rllib.report import summaries as S
from cast_rllib.report.data import RETURN, SPEARMAN, STEPS, RunData
from cast_rllib.report.results import export_results, load_results


def _run(returns: list[float], method: str = "cast", seed: int = 0, every: int = 10,
         steps_per_iteration: int = 2000) -> RunData:
    """A run of ``every * len(returns)`` iterations, evaluated every ``every`` iterations."""
    iterations = np.arange(1, every * len(returns) + 1)
    run = RunData(run_id=f"{method}-{seed}", method=method, n_predators=3, variant="nonlinear",
                  seed=seed, sign=1, status="FINISHED")
    ret = np.full(iterations.size, math.nan)
    ret[every - 1::every] = returns
    run.history[RETURN] = (iterations, ret)
    run.history[STEPS] = (iterations, iterations * float(steps_per_iteration))
    run.history[SPEARMAN] = (iterations, iterations / iterations.size)
    return run


def test_final_and_mean_returns_are_read_at_a_horizon() -> None:
    run = _run([10, 20, 30, 40, 50, 60, 70, 80, 90, 100])  # one evaluation per 20k steps
    assert S.final_return(run) == 80.0  # the last 5: 60 .. 100
    assert S.mean_return(run) == 55.0
    assert S.final_return(run, horizon=100_000) == 30.0  # 10 .. 50
    assert S.mean_return(run, horizon=60_000) == 20.0
    assert S.reached(run, 200_000) and not S.reached(run, 200_001)
    assert S.last_mean(run, SPEARMAN, horizon=20_000, last=2) == pytest.approx(0.095)
    assert math.isnan(S.final_return(run, horizon=10_000))


def test_an_evaluation_carried_into_the_next_iteration_counts_once() -> None:
    """Stores logged before the metrics callback knew which iteration evaluated hold each
    evaluation at its iteration and, repeated, at the next one."""
    run = _run([10, 20, 30, 40, 50, 60])
    iters, values = run.history[RETURN]
    carried = values.copy()
    carried[10::10] = values[9::10][:len(carried[10::10])]  # iteration 11 repeats 10, ...
    run.history[RETURN] = (iters, carried)
    steps, kept = S.evaluations(run)
    assert kept.tolist() == [10, 20, 30, 40, 50, 60] and steps.tolist()[:2] == [10, 20]
    assert S.final_return(run) == 40.0  # the last 5 evaluations, not the last 5 values


def test_flat_metrics_count_an_evaluation_in_its_own_iteration_only() -> None:
    from cast_rllib.algorithms.metrics import flat_metrics

    stats = {"cast/episodes": 2.0, "cast/team_return_sum": 10.0,
             "cast/team_return_sq_sum": 52.0, "cast/catches_sum": 1.0}
    result = {"evaluation": {"env_runners": stats}, "env_runners": stats}
    assert flat_metrics(result)["eval/episode_return_mean"] == 5.0
    assert math.isnan(flat_metrics(result, evaluated=False)["eval/episode_return_mean"])
    assert flat_metrics(result, evaluated=False)["train/episode_return_mean"] == 5.0


def test_windows_and_the_late_fall() -> None:
    rising = _run([10, 20, 30, 40], every=25)  # evaluations at 50k, 100k, 150k, 200k
    np.testing.assert_allclose(S.window_means(rising, width=100_000), [15.0, 35.0])
    assert S.late_fall(S.window_means(rising, width=100_000)) == -20.0  # no fall
    falling = _run([10, 50, 40, 20], every=25)
    assert S.late_fall(S.window_means(falling, width=100_000)) == 0.0  # 30 against 30
    assert S.late_fall(np.array([50.0, 80.0, 60.0])) == 20.0
    assert math.isnan(S.late_fall(np.array([50.0])))


def test_gap_closed() -> None:
    assert S.gap_closed(100.0, 80.0, 120.0) == 0.5
    assert S.gap_closed(70.0, 80.0, 120.0) == -0.25
    assert math.isnan(S.gap_closed(70.0, 80.0, 80.0))
    assert math.isnan(S.gap_closed(math.nan, 80.0, 120.0))


def test_results_round_trip_keeps_evaluations_and_thins_the_rest(tmp_path) -> None:
    runs = [_run([1.5, 2.25, 3.0], seed=s) for s in (0, 1)] + [_run([5.0, 6.0], "gt")]
    path = export_results(runs, tmp_path / "r.json.gz", source="unit")
    with gzip.open(path, "rt") as fh:
        assert json.load(fh)["source"] == "unit"
    first = path.read_bytes()
    assert first[4:8] == bytes(4)  # no time in the gzip header: the same runs, the same bytes
    assert export_results(runs, path, source="unit").read_bytes() == first
    back = load_results(path)
    assert [(r.method, r.seed, r.variant, r.n_predators, r.sign, r.status) for r in back] == \
        [(r.method, r.seed, r.variant, r.n_predators, r.sign, r.status) for r in runs]
    for old, new in zip(runs, back):
        assert S.final_return(new) == S.final_return(old)
        assert S.mean_return(new) == S.mean_return(old)
        steps, values = new.curve(SPEARMAN)
        assert steps.tolist() == list(range(10, 10 * (steps.size + 1), 10))  # every 10th
        np.testing.assert_allclose(values, old.curve(SPEARMAN)[1][steps - 1], rtol=1e-6)
    two = load_results(path, path)
    assert len(two) == 2 * len(runs)
    picked = load_results(f"{path}:gt", f"{path}:cast")
    assert [(r.method, r.seed) for r in picked] == [("gt", 0), ("cast", 0), ("cast", 1)]
    with pytest.raises(ValueError, match=r"holds no runs of method\(s\) \['qmix'\]"):
        load_results(f"{path}:gt,qmix")


def test_a_live_metric_reads_the_same_stretch_of_a_store_and_of_its_results_file(tmp_path) -> None:
    """The live metrics average the last 100k env steps: every iteration of a store, every
    10th of its exported file; a count of points (the last 50) would read 500k steps of the
    file against 100k of the store."""
    run = _run([1.0] * 50, every=10)  # 500 iterations of 2000 steps; Spearman rises linearly
    back = load_results(export_results([run], tmp_path / "r.json.gz"))[0]
    whole, thinned = S.recent_mean(run, SPEARMAN), S.recent_mean(back, SPEARMAN)
    assert whole == pytest.approx(np.mean(np.arange(450, 501) / 500))  # iterations 450..500
    assert thinned == pytest.approx(whole, abs=1e-6)  # 450, 460, ..., 500: the same mean
    assert abs(S.last_mean(back, SPEARMAN) - whole) > 0.1  # the old reading
    assert S.recent_mean(run, SPEARMAN, horizon=200_000) == pytest.approx(
        np.mean(np.arange(50, 101) / 500))
    assert math.isnan(S.recent_mean(run, "missing/metric"))


def test_results_of_another_format_are_refused(tmp_path) -> None:
    path = tmp_path / "old.json.gz"
    with gzip.open(path, "wt") as fh:
        json.dump({"format": 99, "runs": []}, fh)
    with pytest.raises(ValueError, match="format 99"):
        load_results(path)


def test_a_report_of_runs_too_short_to_rank_says_so(tmp_path) -> None:
    """The smoke sweep's length (a few thousand env steps) ranks nothing: the summary and the
    page say so; runs to the separating budget carry no such note."""
    from cast_rllib.report import build_report
    from tracked_store import write_store

    assert S.too_short_note([_run([1.0] * 40)]) == ""  # 800k env steps
    note = S.too_short_note([_run([1.0, 2.0])])  # 40k env steps
    assert "too short to rank the methods" in note and "40,000 env steps" in note
    tracked = write_store(tmp_path / "store", iterations=3)
    out = build_report(tracked.experiment, tmp_path / "report", workdir=tracked.workdir)
    assert out["too_short"]
    summary = (tmp_path / "report" / "summary.md").read_text()
    assert "too short to rank the methods" in summary and "6,000 env steps" in summary
    page = (tmp_path / "report" / "index.html").read_text()
    assert 'id="note"' in page and 'id="parent-run"' in page
    assert out["report_run_id"] in page
    # the comparison table, from the numbers the store holds
    import csv

    with (tmp_path / "report" / "comparison.csv").open() as fh:
        table = {row["method"]: row for row in csv.DictReader(fh)}
    finals = {}
    for trial, axes in tracked.axes.items():  # 3 evaluations: the final is their mean
        values = [v for _, v in tracked.logged[trial]["eval/episode_return_mean"]]
        finals.setdefault(axes["method"], []).append(np.mean(values))
    assert set(table) == set(finals) and "comparison.md" in out["files"]
    for method, values in finals.items():
        assert table[method]["final return"] == f"{np.mean(values):.1f} ± {np.std(values):.1f}"
        assert table[method]["wall s / trial"] == "4"  # time_total_s 4.5 at iteration 3
    best = max(finals, key=lambda m: np.mean(finals[m]))
    assert table[best]["rank"] == "1"
    # the credit tables: each learned reward's live metric over the last 100k env steps
    # (here all 3 iterations), the methods without it marked
    with (tmp_path / "report" / "catch_share.csv").open() as fh:
        shares = {row["method"]: row["nonlinear N=3"] for row in csv.DictReader(fh)}
    logged = [np.mean([v for _, v in tracked.logged[trial]["decomposition/catch_share"]])
              for trial, axes in tracked.axes.items() if axes["method"] == "cast"]
    assert shares == {"cast": f"{np.mean(logged):.2f} ± {np.std(logged):.2f}", "episodic": "—"}
    assert {"catch_share.md", "spearman.md", "catches.md"} <= set(out["files"])
    with (tmp_path / "report" / "catches.csv").open() as fh:  # every method's policy
        catches = {row["method"]: row["nonlinear N=3"] for row in csv.DictReader(fh)}
    for method in catches:
        logged = [np.mean([v for _, v in tracked.logged[trial]["eval/catches_per_episode"]])
                  for trial, axes in tracked.axes.items() if axes["method"] == method]
        assert catches[method] == f"{np.mean(logged):.2f} ± {np.std(logged):.2f}"
    assert set(catches) == {"cast", "episodic"}


def test_the_comparison_ranks_both_summaries_and_places_each_method_in_the_gap() -> None:
    from cast_rllib.report.comparison import comparison, table

    runs = []
    for method, curves in (("episodic", [[10, 20, 30, 40, 50, 60]] * 2),
                           ("gt", [[50, 60, 70, 80, 90, 110], [50, 60, 70, 80, 90, 90]]),
                           ("cast", [[20, 40, 60, 60, 60, 60], [20, 40, 60, 80, 80, 80]]),
                           ("qmix", [[0, 0, 0, 0, 0, 30]])):  # one seed: no std
        for seed, values in enumerate(curves):
            run = _run(values, method=method, seed=seed)
            iters = run.history[STEPS][0]
            run.history["time_total_s"] = (iters, iters * (3.0 if method == "cast" else 1.0))
            runs.append(run)
    rows = {r.method: r for r in comparison(runs, ["cast", "gt", "episodic", "qmix"])}
    # final: the last 5 evaluations; mean: all six
    assert rows["episodic"].final == (40.0, 0.0) and rows["gt"].final == (80.0, 2.0)
    assert rows["cast"].final == (62.0, 6.0) and rows["cast"].mean == (55.0, 5.0)
    assert [rows[m].final_rank for m in ("gt", "cast", "episodic", "qmix")] == [1, 2, 3, 4]
    assert rows["qmix"].final[0] == 6.0 and math.isnan(rows["qmix"].final[1])
    assert rows["cast"].final_gap == pytest.approx((62 - 40) / (80 - 40))
    assert rows["cast"].mean_gap == pytest.approx((55 - 35) / (rows["gt"].mean[0] - 35))
    assert rows["gt"].final_gap == 1.0 and rows["episodic"].mean_gap == 0.0
    assert rows["cast"].wall_seconds == 180.0 and rows["cast"].steps_per_second == pytest.approx(
        120_000 / 180.0)
    cells = {c[2]: c for c in table(list(rows.values()))}
    assert cells["cast"][4] == "62.0 ± 6.0" and cells["cast"][6] == "55 %"
    assert cells["cast"][10] == "180" and cells["cast"][11] == "667"
    assert cells["qmix"][3] == "1" and cells["qmix"][4] == "6.0" and cells["qmix"][5] == "4"


def test_a_one_seed_cell_has_no_std() -> None:
    """Every table of the report writes one seed's value alone: its std is undefined."""
    from cast_rllib.report.summaries import mean_std_text, seed_stats

    assert mean_std_text(seed_stats([1.0, 3.0, math.nan])) == "2.0 ± 1.0"
    assert mean_std_text(seed_stats([0.634]), digits=2) == "0.63"
    assert mean_std_text(seed_stats([math.nan])) == "—"


def test_the_wall_clock_counts_checkpoints_and_leaves_out_a_restore_s_downtime() -> None:
    """Iterations of 2 s by Tune's clock; a checkpoint after iteration 2 that waits 30 s (a
    pending fit); the machine goes down after iteration 4 and the trial resumes from
    iteration 3's checkpoint an hour later (iteration 4 replayed, 3 s this time)."""
    from types import SimpleNamespace as P

    from cast_rllib.report.comparison import comparison
    from cast_rllib.report.data import TIME, WALL, wall_history

    ms = 1000
    points = [P(step=1, value=2.0, timestamp=100 * ms), P(step=2, value=4.0, timestamp=102 * ms),
              P(step=3, value=6.0, timestamp=134 * ms), P(step=4, value=8.0, timestamp=136 * ms),
              P(step=4, value=9.0, timestamp=3800 * ms), P(step=5, value=11.0, timestamp=3802 * ms)]
    steps, wall = wall_history(points)
    assert steps.tolist() == [1, 2, 3, 4, 5]
    assert wall.tolist() == [2.0, 4.0, 36.0, 39.0, 41.0]  # not 8 (Tune's) and not 3700
    imported = [P(step=s, value=2.0 * s, timestamp=0) for s in (1, 2, 3)]  # no timestamps
    assert wall_history(imported)[1].tolist() == [2.0, 4.0, 6.0]
    run = _run([1.0, 2.0], method="stas")
    iters = run.history[STEPS][0]
    run.history[TIME] = (iters, iters * 1.0)
    run.history[WALL] = (iters, iters * 3.0)
    assert comparison([run], ["stas"])[0].wall_seconds == 3.0 * iters[-1]


def test_committed_results_rebuild_the_report_in_a_fresh_store(tmp_path, capsys) -> None:
    """export (as a function, and as `cast-rllib report --export`) -> a file -> `cast-rllib
    report --results` on another machine (a fresh store): the same comparison table; a
    second import under the same name is refused."""
    from cast_rllib.cli import main
    from cast_rllib.report import build_report
    from cast_rllib.report.build import REPORT_KEYS
    from cast_rllib.report.data import load_runs, select_runs
    from tracked_store import write_store

    tracked = write_store(tmp_path / "store", iterations=4)
    build_report(tracked.experiment, tmp_path / "here", workdir=tracked.workdir,
                 log_to_mlflow=False)
    runs = select_runs(load_runs(tracked.experiment, workdir=tracked.workdir,
                                 keys=None)).runs
    assert set(REPORT_KEYS) <= set().union(*(r.history for r in runs))
    path = export_results(runs, tmp_path / "results.json.gz", source="smoke")
    cli_path = tmp_path / "cli.json.gz"
    assert main(["report", "--experiment", tracked.experiment, "--out", str(tmp_path / "cli"),
                 "--mlflow-uri", tracked.uri, "--export", str(cli_path)]) == 0
    with gzip.open(path, "rt") as a, gzip.open(cli_path, "rt") as b:
        assert json.load(a)["runs"] == json.load(b)["runs"]  # every metric, every run
    fresh = f"sqlite:///{tmp_path / 'fresh' / 'mlflow.db'}"
    (tmp_path / "fresh").mkdir()
    assert main(["report", "--experiment", "rebuilt", "--out", str(tmp_path / "there"),
                 "--results", str(path), "--mlflow-uri", fresh]) == 0
    here = (tmp_path / "here" / "comparison.csv").read_text()
    there = (tmp_path / "there" / "comparison.csv").read_text()
    assert here == there and len(here.splitlines()) == 1 + len({r.method for r in runs})
    assert (tmp_path / "there" / "learning_curves.png").exists()
    assert main(["report", "--experiment", "rebuilt", "--out", str(tmp_path / "again"),
                 "--results", str(path), "--mlflow-uri", fresh]) == 2
    assert "already holds trial runs" in capsys.readouterr().err


def _trial(method: str, seed: int, iterations: int, status: str = "FINISHED") -> RunData:
    run = _run([1.0] * (iterations // 10), method=method, seed=seed)
    run.history["training_iteration"] = (np.arange(1, iterations + 1),
                                         np.arange(1, iterations + 1, dtype=float))
    run.status = status
    return run


def test_a_sweep_spread_over_machines_skips_its_committed_trials_and_accumulates(
        tmp_path, capsys) -> None:
    """`sweep --skip-done FILE` leaves out the trials FILE holds finished at the sweep's
    iterations (not a shorter or failed one); `report --export` into the same file keeps the
    file's other trials, and refuses a file of another experiment."""
    from cast_rllib.cli import main
    from cast_rllib.report.results import export_merged, finished_trials
    from cast_rllib.tune import load_sweep
    from cast_rllib.tune.schema import parse_sweep

    first = [_trial("gt", 0, 50), _trial("gt", 1, 40), _trial("episodic", 0, 50, "FAILED")]
    path, kept = export_merged(first, tmp_path / "f.json.gz", source="fig")
    assert kept == 0
    done = finished_trials(load_results(path), iterations=50)
    assert done == [{"method": "gt", "n_predators": 3, "variant": "nonlinear", "seed": 0,
                     "sign": 1}]
    sweep = parse_sweep({"name": "fig", "iterations": 50, "grid": {
        "method": ["gt", "episodic"], "seed": [0, 1]}})
    assert [(t["method"], t["seed"]) for t in sweep.without(done).trials()] == [
        ("gt", 1), ("episodic", 0), ("episodic", 1)]
    # a second sitting's trials go into the same file; its rerun of gt 1 replaces the old one
    path, kept = export_merged([_trial("gt", 1, 50), _trial("episodic", 1, 50)], path,
                               source="fig")
    assert kept == 2  # gt 0 and the failed episodic 0
    held = {(r.method, r.seed): r for r in load_results(path)}
    assert sorted(held) == [("episodic", 0), ("episodic", 1), ("gt", 0), ("gt", 1)]
    assert held[("gt", 1)].history["training_iteration"][1].max() == 50
    with pytest.raises(ValueError, match="holds results of 'fig', not of 'other'"):
        export_merged(first, path, source="other")
    # the CLI: every trial done -> nothing starts (no Ray), exit 0
    yaml_path = tmp_path / "fig.yaml"
    yaml_path.write_text("name: fig\niterations: 50\ngrid: {method: [gt], seed: [0]}\n")
    assert main(["sweep", str(yaml_path), "--skip-done", str(path),
                 "--storage", str(tmp_path / "runs")]) == 0
    assert "1 of 1 trials finished" in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()
    assert load_sweep(yaml_path).without(done).skip
    from cast_rllib.tune.errors import SweepConfigError
    with pytest.raises(SweepConfigError, match=r"unknown key\(s\) \['skip'\]"):
        parse_sweep({"name": "fig", "grid": {"method": ["gt"]}, "skip": []})


def test_runs_read_at_a_horizon_as_they_stood_then() -> None:
    """``RunData.upto`` cuts every history after the horizon's last iteration (and drops the
    end-of-run causal mask of a cut run); ``at_horizon`` leaves out the runs that stopped
    earlier and says so, and refuses a horizon that no run reached."""
    long, short = _run([1.0, 2.0, 3.0, 4.0], seed=0), _run([5.0, 6.0], seed=1)  # 80k / 40k
    long.causal_mask = short.causal_mask = {"soft": [[0.5]]}
    cut = long.upto(60_000)  # 30 iterations, 3 evaluations
    assert all(x.max() == 30 for x, _ in cut.history.values())
    assert S.final_return(cut) == 2.0 and cut.causal_mask is None
    assert S.final_return(long) == 2.5 and long.causal_mask is not None  # the run unchanged
    assert short.upto(40_000) is short  # nothing beyond the horizon: the run itself
    kept, note = S.at_horizon([long, short], 60_000)
    assert [r.seed for r in kept] == [0] and S.final_return(kept[0]) == 2.0
    assert note == ("Read at 60,000 env steps; 1 finished runs that stopped earlier "
                    "left out.")
    with pytest.raises(ValueError, match="--horizon 90,000: none of the 2 finished runs"):
        S.at_horizon([long, short], 90_000)
    with pytest.raises(ValueError, match="not a positive number of env steps"):
        S.at_horizon([long, short], 0)


def test_a_report_at_a_horizon_reads_every_table_there(tmp_path, capsys) -> None:
    """`cast-rllib report --horizon`: the comparison's final return is the mean of the
    evaluations up to the horizon, the page and summary say where it was read, the files go
    to the parent run's ``report/at_<horizon>`` beside the full report; a horizon no run
    reached or not a count of env steps is refused."""
    import csv

    from mlflow.tracking import MlflowClient

    from cast_rllib.cli import main
    from tracked_store import write_store

    tracked = write_store(tmp_path / "store", iterations=4)  # 2000 env steps an iteration
    out = tmp_path / "at"
    assert main(["report", "--experiment", tracked.experiment, "--out", str(out),
                 "--mlflow-uri", tracked.uri, "--horizon", "4e3"]) == 0
    with (out / "comparison.csv").open() as fh:
        table = {row["method"]: row["final return"] for row in csv.DictReader(fh)}
    finals: dict[str, list[float]] = {}
    for trial, axes in tracked.axes.items():  # the first 2 of 4 evaluations
        values = [v for it, v in tracked.logged[trial]["eval/episode_return_mean"] if it <= 2]
        finals.setdefault(axes["method"], []).append(np.mean(values))
    assert table == {m: f"{np.mean(v):.1f} ± {np.std(v):.1f}" for m, v in finals.items()}
    note = "Read at 4,000 env steps; 0 finished runs that stopped earlier left out."
    assert note in (out / "summary.md").read_text()
    assert note in (out / "index.html").read_text()
    client = MlflowClient(tracked.uri)
    parent = json.loads(capsys.readouterr().out)["report_run_id"]
    assert {a.path for a in client.list_artifacts(parent, "report")} == {"report/at_4000"}
    assert main(["report", "--experiment", tracked.experiment, "--out", str(tmp_path / "x"),
                 "--mlflow-uri", tracked.uri, "--horizon", "10000"]) == 2
    assert "--horizon 10,000: none of the 4 finished runs" in capsys.readouterr().err
    for bad in ("0", "1.5", "abc"):
        with pytest.raises(SystemExit):
            main(["report", "--experiment", tracked.experiment, "--out", str(tmp_path / "y"),
                  "--horizon", bad])
        assert "not a positive whole number of env steps" in capsys.readouterr().err
