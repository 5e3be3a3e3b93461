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
}
# A test whose code, or that of a helper of its module that it calls (or a script of its module
# that it runs), builds an algorithm or starts Ray is slow wherever it is.
SLOW_CALLS = ("build_algo(", "ensure_ray(", "run_sweep(", "ray.init(")


def _calls_slow(function, module, seen: set) -> bool:
    """Whether ``function``'s source, that of a function of ``module`` it names (followed
    down) or a string of ``module`` it names (a script run in a child) holds one of
    :data:`SLOW_CALLS`."""
    if function in seen:
        return False
    seen.add(function)
    try:
        source = inspect.getsource(function)
    except (OSError, TypeError):
        return False
    if any(call in source for call in SLOW_CALLS):
        return True
    helpers = [getattr(module, name, None) for name in function.__code__.co_names]
    if any(isinstance(h, str) and any(call in h for call in SLOW_CALLS) for h in helpers):
        return True
    return any(inspect.isfunction(h) and h.__module__ == module.__name__
               and _calls_slow(h, module, seen) for h in helpers)


def _is_slow(item: pytest.Item) -> bool:
    module = getattr(item, "module", None)
    name = module.__name__.rpartition(".")[2] if module is not None else ""
    function = getattr(item, "function", None)
    if name in SLOW_MODULES or (function is not None and function.__name__ in SLOW_TESTS):
        return True
    return function is not None and module is not None and _calls_slow(function, module, set())


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    slow = pytest.mark.slow
    for item in items:
        if _is_slow(item):
            item.add_marker(slow)
