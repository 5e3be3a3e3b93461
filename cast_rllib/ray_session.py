"""Starting Ray the one way the project does: an existing session is reused, else a local one."""

from __future__ import annotations


def ensure_ray(address: str | None = None) -> None:
    """Connect to ``address`` (a running cluster), or start a local Ray without its dashboard,
    unless this process is already connected (a Tune trial, a user's own ``ray.init``, an
    RLlib algorithm that started Ray). Ray's workers import what the driver's script
    directory and working directory hold, so a user's own decomposer module there unpickles
    in the fit worker too."""
    import ray

    if ray.is_initialized():
        return
    if address:
        ray.init(address=address)
    else:
        ray.init(include_dashboard=False)
