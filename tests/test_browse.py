"""What a researcher browses: the report's ``index.html`` opened in real headless Chromium,
and an MLflow server on loopback read back through the REST API the UI uses."""

from __future__ import annotations

import json
import os
import socket
import urllib.parse
import urllib.request
from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pytest
from mlflow.tracking import MlflowClient
from proc_sockets import LOOPBACK, listening_sockets, process_tree
from tracked_store import METRICS, TrackedStore, write_store

from cast_rllib.report import build_report
from cast_rllib.report.browser import chromium_available, check_page
from cast_rllib.report.data import RunData
from cast_rllib.report.html import markdown_to_html, run_url, write_index

UI_BASE = "http://127.0.0.1:5999"


@pytest.fixture(scope="module")
def tracked(tmp_path_factory) -> TrackedStore:
    return write_store(tmp_path_factory.mktemp("tracked"))


@pytest.fixture(scope="module")
def chromium() -> None:
    """Chromium is part of the test setup: missing under CI is a failure, elsewhere a skip
    (before the store is written)."""
    if chromium_available():
        return
    message = "headless Chromium missing (apt-get install chromium chromium-driver)"
    if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
        pytest.fail(message)
    pytest.skip(message)


def _artifact_names(client: MlflowClient, run_id: str, path: str | None = None) -> set[str]:
    names = set()
    for item in client.list_artifacts(run_id, path):
        names |= _artifact_names(client, run_id, item.path) if item.is_dir else {
            Path(item.path).name}
    return names


def test_report_page_renders_in_a_headless_browser(chromium, tracked, tmp_path) -> None:
    out = build_report(tracked.experiment, tmp_path / "report", workdir=tracked.workdir,
                       ui_base=UI_BASE)
    assert out["files"][-1] == "index.html"
    client = MlflowClient(tracked.uri)
    exp = client.get_experiment_by_name(tracked.experiment)
    report_runs = client.search_runs([exp.experiment_id], filter_string="tags.report = 'true'")
    assert report_runs and "index.html" in _artifact_names(client, report_runs[0].info.run_id)
    assert out["report_run_id"] == report_runs[0].info.run_id  # the sweep's parent run

    index = tmp_path / "report" / "index.html"
    page = check_page(index.as_uri(), tmp_path / "index.png", wait_css="#runs", full_page=True)
    figures = [f for f in out["files"] if f.endswith(".png")]
    assert len(figures) == 2 and page.images == len(figures)  # curves + causal structure
    assert page.broken_images == []
    shot = mpimg.imread(page.screenshot)
    assert shot.shape[1] == 1280 and shot.shape[0] > 900  # the whole page, taller than a screen
    colours = np.unique(shot.reshape(-1, shot.shape[2]), axis=0)
    assert len(colours) > 100, len(colours)  # figures and text, not a blank page

    assert page.title == f"{tracked.experiment}: report"
    # comparison, Spearman, catch share, catches, final returns, chosen signs, runs
    assert page.tables == 7
    assert "nonlinear N=3" in page.text and "Chosen signs" in page.text
    assert "Catch share" in page.text
    trial_runs = client.search_runs([exp.experiment_id], filter_string="tags.trial_id != ''")
    assert len(trial_runs) == len(tracked.axes)
    for run in trial_runs:
        assert run_url(UI_BASE, exp.experiment_id, run.info.run_id) in page.links
    assert any(link.startswith("data:text/csv;base64,") for link in page.links)
    # the sweep's parent run, which holds the report, is linked; 6k env steps rank nothing
    assert run_url(UI_BASE, exp.experiment_id, out["report_run_id"]) in page.links
    assert "too short to rank the methods" in page.text and out["too_short"]


def test_report_page_escapes_text(tmp_path) -> None:
    run = RunData(run_id="r1", method="<script>alert(1)</script>", n_predators=3,
                  variant="a&b", seed=0, sign=-1, status="FINISHED")
    (tmp_path / "t.md").write_text("# A <b> & `x<y`\n\n| h<1> | **b&** |\n|---|---|\n| <i> | 2 |\n")
    write_index(tmp_path, "exp <&>", "7", ["t.md"], [run], {"r1"}, ui_base="http://h/")
    text = (tmp_path / "index.html").read_text()
    assert "<script>" not in text and "&lt;script&gt;alert(1)&lt;/script&gt;" in text
    assert "a&amp;b" in text and "<td>-1</td>" in text and "exp &lt;&amp;&gt;" in text
    assert 'href="http://h/#/experiments/7/runs/r1"' in text
    assert markdown_to_html("# A <b> & `x<y`\n\n| h<1> | **b&** |\n|---|---|\n| <i> | 2 |\n") \
        == ("<h2>A &lt;b&gt; &amp; <code>x&lt;y</code></h2>\n<table><thead><tr><th>h&lt;1&gt;"
            "</th><th><strong>b&amp;</strong></th></tr></thead><tbody><tr><td>&lt;i&gt;</td>"
            "<td>2</td></tr></tbody></table>")


def _api(url: str, endpoint: str, body: dict | None = None, **query: str) -> dict:
    """One MLflow REST call (POST with a JSON body, else GET with ``query``)."""
    full = f"{url}/api/2.0/mlflow/{endpoint}"
    if body is None:
        request = urllib.request.Request(f"{full}?{urllib.parse.urlencode(query)}")
    else:
        request = urllib.request.Request(full, data=json.dumps(body).encode(),
                                         headers={"Content-Type": "application/json"})
    with urllib.request.urlopen(request, timeout=30) as response:
        return json.load(response)


def test_mlflow_server_serves_the_store_on_loopback(tracked) -> None:
    from cast_rllib.ray_reaper import start_time
    from cast_rllib.report.mlflow_ui import mlflow_ui

    client = MlflowClient(tracked.uri)
    exp = client.get_experiment_by_name(tracked.experiment)
    stored = {r.info.run_id: r for r in client.search_runs([exp.experiment_id])}
    with mlflow_ui(tracked.uri) as ui:
        tree = process_tree(ui.process.pid)
        started = {pid: start_time(pid) for pid in tree}
        sockets = listening_sockets(tree)
        port = int(ui.url.rsplit(":", 1)[1])
        assert port in {s[2] for s in sockets}
        assert all(address in LOOPBACK for _, address, _ in sockets), sockets
        with urllib.request.urlopen(ui.url + "/", timeout=30) as response:
            assert b'<div id="root"' in response.read()  # the UI's page

        found = _api(ui.url, "experiments/get-by-name", experiment_name=tracked.experiment)
        assert found["experiment"]["experiment_id"] == exp.experiment_id
        runs = _api(ui.url, "runs/search", {"experiment_ids": [exp.experiment_id],
                                            "max_results": 1000})["runs"]
        assert {r["info"]["run_id"] for r in runs} == set(stored)
        trials = 0
        for run in runs:
            run_id = run["info"]["run_id"]
            tags = {t["key"]: t["value"] for t in run["data"].get("tags", [])}
            params = {p["key"]: p["value"] for p in run["data"].get("params", [])}
            assert run["info"]["status"] == stored[run_id].info.status
            assert tags == stored[run_id].data.tags and params == stored[run_id].data.params
            if "trial_id" not in tags:
                continue  # the sweep's parent / report run
            trials += 1
            axes = tracked.axes[tags["trial_id"]]
            assert run["info"]["status"] == "FINISHED" and params
            assert {k: tags[k] for k in axes} == {k: str(v) for k, v in axes.items()}
            for key in METRICS:
                history = _api(ui.url, "metrics/get-history", run_id=run_id,
                               metric_key=key)["metrics"]
                points = sorted((m["step"], m["value"]) for m in history)
                assert points == tracked.logged[tags["trial_id"]][key], key
                assert points == sorted((m.step, m.value)
                                        for m in client.get_metric_history(run_id, key))
        assert trials == len(tracked.axes)
    alive = [pid for pid, t in started.items() if start_time(pid) == t]
    assert alive == []  # the server and its workers are gone
    with pytest.raises(OSError):
        socket.create_connection(("127.0.0.1", port), timeout=5).close()
