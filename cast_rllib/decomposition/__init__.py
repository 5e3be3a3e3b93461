"""Return decomposition models (pure numpy + torch; nothing here imports Ray).

``CASTModel`` (paper Sec. 2.3), its ablations ``CASTLinear`` (CAST-L) and ``CATeam`` (CA-T),
all under the :class:`RewardDecomposer` protocol, fitted on :class:`TrajectoryBatch`es.
"""

from cast_rllib.decomposition.batch import TrajectoryBatch
from cast_rllib.decomposition.cast import CASTLinear, CASTModel, CATeam
from cast_rllib.decomposition.config import CASTConfig
from cast_rllib.decomposition.protocol import RewardDecomposer

__all__ = ["CASTConfig", "CASTLinear", "CASTModel", "CATeam", "RewardDecomposer",
           "TrajectoryBatch"]
