"""The ``cast-rllib`` command line."""

from __future__ import annotations

import json

from cast_rllib.cli import main


def test_demo_json(capsys) -> None:
    assert main(["demo", "--episodes", "5", "--output", "json", "--n-predators", "6"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["episodes"] == 5 and out["n_predators"] == 6
    assert out["env_steps_per_second"] > 0


def test_demo_bad_input(capsys) -> None:
    assert main(["demo", "--n-predators", "0"]) == 2
    assert "n_predators must be an integer >= 1" in capsys.readouterr().err
