"""``explain``: a trained checkpoint's credits, causal structure and files."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from cast_rllib.explain import algorithm_dir, explain, load_algorithm, write_explanation
from rllib_helpers import tiny_config

FAST_FIT = {"warmup_episodes": 8, "fit_every": 1, "trans_steps": 5, "inv_steps": 5,
            "async_fit": False, "fit_batch_size": 32}


@pytest.fixture(scope="module")
def cast_checkpoint(tmp_path_factory):
    """A ``train``-style checkpoint dir (``DIR/checkpoint``) of a CAST run with two fits."""
    root = tmp_path_factory.mktemp("explain")
    algo = tiny_config("cast", variant="nonlinear", seed=3, redistribution=FAST_FIT,
                       sign=-1).build_algo()
    try:
        for _ in range(2):
            algo.train()
        algo.save_to_path(str(root / "checkpoint"))
    finally:
        algo.stop()
    return root


def test_explain_writes_the_models_credits(cast_checkpoint, tmp_path) -> None:
    assert algorithm_dir(cast_checkpoint) == (cast_checkpoint / "checkpoint").resolve()
    algo = load_algorithm(cast_checkpoint)
    try:
        expl = explain(algo, episodes=3)
        files = write_explanation(expl, tmp_path / "out")
        piece = algo.learner_group._learner.reward_redistribution
        expected = piece.cfg.sign * piece.decomposer.redistribute(expl.batch)
    finally:
        algo.stop()
    assert piece.cfg.sign == -1
    b, t, n = expl.credits.shape
    assert (b, n) == (3, 3) and t == 25 and expl.lengths.tolist() == [25, 25, 25]
    np.testing.assert_allclose(expl.credits, expected, rtol=0, atol=0)
    names = {p.name for p in files}
    assert {"episode_0.png", "episode_2.png", "causal_structure.png", "hard_mask.csv",
            "credits.json", "credits.csv"} <= names
    doc = json.loads((tmp_path / "out" / "credits.json").read_text())
    assert doc["method"] == "cast" and len(doc["episodes"]) == 3
    np.testing.assert_allclose(np.array(doc["episodes"][1]["credits"]), expected[1], rtol=1e-6)
    assert np.array(doc["episodes"][0]["true_individual"]).shape == (25, 3)
    # Predator-Prey names its observation dims and says which ones its reward reads
    assert doc["obs_names"][:4] == ["vel x", "vel y", "pos x", "pos y"]
    assert expl.reward_dims is not None and expl.reward_dims.shape == expl.soft_mask.shape
    with (tmp_path / "out" / "credits.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 3 * 25 * 3
    assert float(rows[4]["credit"]) == pytest.approx(float(expected[0, 1, 1]), rel=1e-5)
    with (tmp_path / "out" / "hard_mask.csv").open() as f:
        table = list(csv.reader(f))
    assert table[0][1:] == doc["obs_names"] and len(table) == 1 + 3
    np.testing.assert_allclose(np.array(table[1][1:], dtype=float), expl.hard_mask[0], atol=1e-4)
    # the catch credit: the live metric on these episodes, over all agents and per agent
    from cast_rllib.decomposition.metrics import catch_credit
    from cast_rllib.explain import catch_credit_of

    credit = json.loads((tmp_path / "out" / "catch_credit.json").read_text())
    assert set(credit["per_agent"]) == set(expl.agent_ids)
    z, share = catch_credit(expl.credits, expl.catches, expl.batch.mask)
    assert credit["catch_steps"] == int((expl.catches > 0).sum())
    if credit["catch_steps"]:
        assert credit["z"] == pytest.approx(z) and credit["share"] == pytest.approx(share)
        assert catch_credit_of(expl)["z"] == pytest.approx(z)
    else:
        assert credit["z"] is None and np.isnan(z)


def test_explain_shows_the_reward_after_the_runs_reward_map(cast_checkpoint) -> None:
    """With a ``reward_map`` the policy learns from the mapped reward, and explain shows that:
    here "transformed" in full, Phi_trans's r_tilde (oriented by Q: the run's sign -1 does not
    flip it)."""
    algo = load_algorithm(cast_checkpoint)
    try:
        piece = algo.learner_group._learner.reward_redistribution
        piece.cfg.reward_map, piece.cfg.reward_map_ramp = "transformed", None
        expl = explain(algo, episodes=2)
        expected = piece.decomposer.transformed_rewards(expl.batch)
        assert piece.cfg.sign == -1
    finally:
        algo.stop()
    mask = expl.batch.mask
    np.testing.assert_allclose(expl.credits[mask], expected[mask], rtol=0, atol=1e-12)
    assert not np.allclose(expl.credits[mask],
                           piece.cfg.sign * piece.decomposer.redistribute(expl.batch)[mask])


def test_explain_refuses_what_it_cannot_explain(tmp_path) -> None:
    with pytest.raises(ValueError, match="not an RLlib checkpoint"):
        algorithm_dir(tmp_path)
    algo = tiny_config("gt").build_algo()
    try:
        algo.train()
        with pytest.raises(ValueError, match="no learned reward model"):
            explain(algo, episodes=1)
    finally:
        algo.stop()


@pytest.mark.parametrize("method", ["cast_l", "stas"])
def test_explain_gives_credits_only_where_no_mask_is_learned(method, tmp_path) -> None:
    redistribution = {**FAST_FIT, "fit_batch_size": 16}
    if method == "stas":  # STAS has its own update count
        redistribution.update(fit_batch_size=8, trans_steps=2)
    algo = tiny_config(method, seed=1, redistribution=redistribution).build_algo()
    try:
        for _ in range(2):
            algo.train()
        expl = explain(algo, episodes=2)
        piece = algo.learner_group._learner.reward_redistribution
        np.testing.assert_array_equal(expl.credits, piece.decomposer.redistribute(expl.batch))
    finally:
        algo.stop()
    names = {p.name for p in write_explanation(expl, tmp_path)}
    assert expl.soft_mask is None and "causal_structure.png" not in names
    assert {"episode_1.png", "credits.json", "credits.csv"} <= names
    assert json.loads((tmp_path / "credits.json").read_text())["method"] == method
