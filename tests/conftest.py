"""The test tiers: ``pytest -m "not slow"`` runs the fast ones (no Ray, no training, no long
fit); CI runs everything. Tests are marked here, by module and by name, so that no test file
needs a marker of its own."""

from __future__ import annotations

import inspect

import pytest

# Every test of these modules starts Ray, trains, runs a sweep, a cluster, a browser or
# long fits.
SLOW_MODULES = {
    "test_baselines", "test_batched_sampling", "test_browse", "test_cli", "test_cluster",
    "test_connector", "test_decomposition_recovery", "test_explain", "test_security",
    "test_sweep", "test_train_batch", "test_training",
}
# Slow tests of otherwise fast modules (by function name): fits of 20 s and more on a busy
# 2-core machine.
SLOW_TESTS = {
    "test_linear_decomposition_recovery",  # test_stas: 1200 updates
    "test_deterministic_inference_state_round_trip_and_masking",  # test_stas
    "test_r_tilde_orientation_follows_each_agents_transformed_reward",
    "test_heldout_r2_of_q_tells_an_explained_return_from_noise",
    "test_same_seed_same_outputs_and_different_seed_differs",
    "test_inv_restarts_keep_the_lowest_heldout_elbo_in_the_first_fit_only",
    "test_mask_lr_steps_phi_cau_alone_at_its_own_rate",
    "test_a_run_with_a_remote_env_runner_restores_exactly",  # test_resume: a Ray in a child
}
# A test whose own code builds an algorithm or starts Ray is slow wherever it is.
SLOW_CALLS = ("build_algo(", "ensure_ray(", "run_sweep(", "ray.init(")


def _is_slow(item: pytest.Item) -> bool:
    module = item.module.__name__.rpartition(".")[2] if getattr(item, "module", None) else ""
    function = getattr(item, "function", None)
    if module in SLOW_MODULES or (function is not None and function.__name__ in SLOW_TESTS):
        return True
    try:
        source = inspect.getsource(function) if function is not None else ""
    except (OSError, TypeError):
        return False
    return any(call in source for call in SLOW_CALLS)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    slow = pytest.mark.slow
    for item in items:
        if _is_slow(item):
            item.add_marker(slow)
