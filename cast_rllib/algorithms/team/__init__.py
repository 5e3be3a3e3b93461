"""Team baselines on RLlib's new API stack: QMIX, COMA, SQDDPG (see :func:`team_config`)."""

from cast_rllib.algorithms.team.batch import EpisodeReplay, TeamBatch, team_batch_from_episodes
from cast_rllib.algorithms.team.config import BASELINES, team_config

__all__ = ["BASELINES", "EpisodeReplay", "TeamBatch", "team_batch_from_episodes", "team_config"]
