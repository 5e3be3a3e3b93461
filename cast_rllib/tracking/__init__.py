"""MLflow tracking: the embedded default store, run naming and metadata, one tracked run per
training run, the sweep's parent run, and the per-trial Tune logger."""

from cast_rllib.tracking.metadata import flat_params, run_name, version_tags
from cast_rllib.tracking.mlflow_logger import MLflowTrialLogger
from cast_rllib.tracking.parent import find_sweep_parent, open_sweep_parent, report_run
from cast_rllib.tracking.run import CONFIG_ARTIFACT, TrackedRun, find_trial_runs
from cast_rllib.tracking.store import TrackingStore, git_commit

__all__ = ["CONFIG_ARTIFACT", "MLflowTrialLogger", "TrackedRun", "TrackingStore",
           "find_sweep_parent", "find_trial_runs", "flat_params", "git_commit", "open_sweep_parent", "report_run",
           "run_name", "version_tags"]
