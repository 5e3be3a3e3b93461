"""RLlib adapters of the return decomposition: the reward-redistribution learner connector."""

from cast_rllib.connectors.learner import CASTPPOTorchLearner
from cast_rllib.connectors.methods import METHODS, all_methods, register_method
from cast_rllib.connectors.config import RedistributionConfig
from cast_rllib.connectors.reward_redistribution import RewardRedistribution

__all__ = ["METHODS", "CASTPPOTorchLearner", "RedistributionConfig", "RewardRedistribution",
           "all_methods", "register_method"]
