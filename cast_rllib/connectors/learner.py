"""``CASTPPOTorchLearner``: PPO's torch Learner with the reward redistribution installed.

RLlib 2.61's Learner neither checkpoints learner connectors nor lets a config-level connector
see raw episodes (decision "connector-placement"), so this subclass

* inserts :class:`RewardRedistribution` *before* ``AddOneTsToEpisodesAndTruncate`` (raw T-step
  episodes; GAE later reads the rewritten rewards) and asserts the resulting order;
* builds the train batch in one pass where the episodes allow it
  (:class:`~cast_rllib.connectors.train_batch.CompleteEpisodesToTrainBatch` in place of
  RLlib's seven episode-to-batch pieces, its GAE reading the lengths it records; the same
  batch, ``learner_config_dict["bulk_train_batch"] = False`` keeps the stock pieces);
* adds the connector's state (decomposer weights, optimisers, normaliser statistics, counters
  and, optionally, the trajectory buffer) to ``get_state``/``set_state``, hence to every
  algorithm checkpoint, PPO's adaptive KL coefficients, which RLlib's state leaves out, and,
  as a remote Learner (``num_learners=1``), its process's generators (so that a restored run
  continues exactly; decision "exact-resume");
* sets its process's torch threads from ``learner_config_dict["torch_threads"]`` (decision
  "torch-threads").

Options come from ``config.learner_config_dict["reward_redistribution"]``.
"""

from __future__ import annotations

from typing import Any

from ray.rllib.algorithms.ppo.torch.ppo_torch_learner import PPOTorchLearner
from ray.rllib.connectors.learner import (AddOneTsToEpisodesAndTruncate,
                                          GeneralAdvantageEstimation)

from cast_rllib.connectors.reward_redistribution import RewardRedistribution
from cast_rllib.connectors.train_batch import (REPLACED, CompleteEpisodesToTrainBatch,
                                               GeneralAdvantageEstimationFromLengths)
from cast_rllib.process_rng import add_learner_rng, load_learner_rng
from cast_rllib.process_threads import apply_torch_threads

STATE_KEY = "reward_redistribution"
BULK_KEY = "bulk_train_batch"
KL_STATE_KEY = "curr_kl_coeffs"


class CASTPPOTorchLearner(PPOTorchLearner):
    """PPO learner whose rewards come from a :class:`RewardRedistribution` piece."""

    def build(self) -> None:
        super().build()
        apply_torch_threads(self.config.learner_config_dict)  # decision "torch-threads"
        if self.config.num_learners > 1:
            raise ValueError(
                f"reward redistribution supports num_learners 0 or 1 (one decomposer fitted on "
                f"all episodes), got num_learners={self.config.num_learners}: with several "
                "Learners each would see only its shard of the episodes")
        options: dict[str, Any] = dict(self.config.learner_config_dict.get(STATE_KEY, {}))
        self.reward_redistribution = RewardRedistribution(config=options)
        pipeline = self._learner_connector
        bulk = self.config.learner_config_dict.get(BULK_KEY, True)
        anchor = (CompleteEpisodesToTrainBatch if bulk and _install_bulk_train_batch(pipeline)
                  else AddOneTsToEpisodesAndTruncate)
        pipeline.insert_before(anchor, self.reward_redistribution)
        names = [type(c).__name__ for c in pipeline.connectors]
        if names.index("RewardRedistribution") + 1 != names.index(anchor.__name__):
            raise RuntimeError(f"RewardRedistribution was not placed before "
                               f"{anchor.__name__}: {names}")

    def shutdown(self) -> None:
        self.reward_redistribution.close()  # the background fit worker
        super().shutdown()

    def get_state(self, components=None, *, not_components=None, **kwargs) -> dict[str, Any]:
        state = super().get_state(components, not_components=not_components, **kwargs)
        if self._check_component(STATE_KEY, components, not_components):
            state[STATE_KEY] = self.reward_redistribution.get_state()
        if self._check_component(KL_STATE_KEY, components, not_components):
            state[KL_STATE_KEY] = {mid: float(coeff) for mid, coeff
                                   in self.curr_kl_coeffs_per_module.items()}
        add_learner_rng(self, state, components, not_components)
        return state

    def set_state(self, state: dict[str, Any]) -> None:
        super().set_state(state)
        if STATE_KEY in state:
            self.reward_redistribution.set_state(state[STATE_KEY])
        for mid, coeff in (state.get(KL_STATE_KEY) or {}).items():
            self.curr_kl_coeffs_per_module[mid].data.fill_(coeff)
        load_learner_rng(self, state)


def _install_bulk_train_batch(pipeline) -> bool:
    """Swap RLlib's episode-to-batch pieces (when they stand exactly as PPO builds them, no
    user piece among them) and its GAE for the one-pass versions of ``train_batch``; whether
    it did."""
    pieces = list(pipeline.connectors)
    kinds = [type(c) for c in pieces]
    n = len(REPLACED)
    if kinds[:n] != list(REPLACED) or kinds[n + 1:] != [GeneralAdvantageEstimation] or \
            type(pieces[n]).__name__ != "NumpyToTensor":
        return False
    gae = pieces[n + 1]
    for kind in REPLACED + (GeneralAdvantageEstimation,):
        pipeline.remove(kind)
    pipeline.prepend(CompleteEpisodesToTrainBatch(stock_pieces=pieces[:n]))
    pipeline.append(GeneralAdvantageEstimationFromLengths(gamma=gae.gamma, lambda_=gae.lambda_))
    return True
