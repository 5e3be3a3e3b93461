"""A process's global random generators (torch, numpy, Python), as one picklable state.

RLlib 2.61's checkpoints hold none of them. A process that draws from them during training
(the trainer process, a remote env runner, a remote Learner: minibatch shuffles, dropout,
coalition samples) would go on from its seed after a restore instead of from where it
stopped; decision "exact-resume". The env runners keep their process's state
(``CountingMultiAgentEnvRunner.rng_state``), a remote Learner its own (``add_learner_rng`` /
``load_learner_rng``).
"""

from __future__ import annotations

import random
from typing import Any

import numpy as np
import torch

PROCESS_RNG_KEY = "cast_process_rng"  # a remote Learner's key in its get_state()


def process_rng_state() -> dict[str, Any]:
    """This process's torch, numpy and Python global generator states."""
    return {"torch": torch.get_rng_state(), "numpy": np.random.get_state(),
            "python": random.getstate()}


def set_process_rng_state(state: dict[str, Any]) -> None:
    """Load a :func:`process_rng_state` into this process's generators."""
    torch.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])
    random.setstate(state["python"])


def owns_process(learner: Any) -> bool:
    """Whether an RLlib Learner is its own actor process (``num_learners >= 1``). With
    ``num_learners=0`` it shares the trainer process, whose generators the training env
    runner's state holds already."""
    return (learner.config.num_learners or 0) >= 1


def add_learner_rng(learner: Any, state: dict[str, Any], components=None,
                    not_components=None) -> None:
    """For a Learner's ``get_state``: a remote Learner's process generators (its minibatch
    shuffles, its losses' samples; RLlib seeds them once, at ``build``) under
    :data:`PROCESS_RNG_KEY`, unless ``components`` / ``not_components`` leave it out (the
    weight syncs ask for the module only)."""
    if owns_process(learner) and learner._check_component(PROCESS_RNG_KEY, components,
                                                          not_components):
        state[PROCESS_RNG_KEY] = process_rng_state()


def load_learner_rng(learner: Any, state: dict[str, Any]) -> None:
    """For the end of a Learner's ``set_state`` (after anything else it loads draws)."""
    if state.get(PROCESS_RNG_KEY) is not None and owns_process(learner):
        set_process_rng_state(state[PROCESS_RNG_KEY])
