"""Return decomposition models (pure numpy + torch; nothing here imports Ray).

``CASTModel`` (paper Sec. 2.3), its ablations ``CASTLinear`` (CAST-L) and ``CATeam`` (CA-T),
and the ``STASModel`` baseline, all under the :class:`RewardDecomposer` protocol, fitted on
:class:`TrajectoryBatch`es.
"""

from cast_rllib.decomposition.batch import TrajectoryBatch
from cast_rllib.decomposition.cast import CASTLinear, CASTModel, CATeam
from cast_rllib.decomposition.config import CASTConfig
from cast_rllib.decomposition.protocol import RewardDecomposer
from cast_rllib.decomposition.stas import STASConfig, STASModel

__all__ = ["CASTConfig", "CASTLinear", "CASTModel", "CATeam", "RewardDecomposer", "STASConfig",
           "STASModel", "TrajectoryBatch"]
