"""MLflow tracking: the embedded default store and the per-trial Tune logger."""

from cast_rllib.tracking.mlflow_logger import MLflowTrialLogger
from cast_rllib.tracking.store import TrackingStore, git_commit

__all__ = ["MLflowTrialLogger", "TrackingStore", "git_commit"]
