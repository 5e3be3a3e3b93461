"""The torch intra-op threads of a process that samples or learns.

``HarnessSettings.torch_threads`` travels in ``learner_config_dict[TORCH_THREADS_KEY]`` to
every process of a run that runs torch: each env runner sets it for its process (with
``num_env_runners=0`` and ``num_learners=0`` the trainer's, which samples and learns) and each
Learner for its own, so that a remote Learner (``num_learners=1``, its own actor process) runs
the same threads instead of Ray's default for an actor (its assigned CPUs); decision
"torch-threads".
"""

from __future__ import annotations

from typing import Any

import torch

TORCH_THREADS_KEY = "torch_threads"  # learner_config_dict key; None: the process's default


def apply_torch_threads(learner_config_dict: dict[str, Any] | None) -> None:
    """Set this process's torch intra-op threads from a ``learner_config_dict``; a missing
    or None entry leaves the process's default."""
    threads = (learner_config_dict or {}).get(TORCH_THREADS_KEY)
    if threads:
        torch.set_num_threads(int(threads))
