"""Reports from the MLflow store: learning curves, the Spearman table, causal structure."""

from cast_rllib.report.build import build_report

__all__ = ["build_report"]
