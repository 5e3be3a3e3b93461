"""Starting Ray the one way the project does: an existing session is reused, else a local one.

A local Ray started here requires a token from every client (Ray's token authentication,
``RAY_AUTH_MODE=token``; decision "local-ray-auth"): Ray 2.61 binds its GCS, raylet and
worker gRPC servers and its agents to every interface whatever node address it is given,
so on a shared network the token is what keeps other hosts out. The token is random, lives
in a file only this user can read, and reaches Ray's processes (and nothing else) through
the environment they inherit. A user who set ``RAY_AUTH_MODE`` keeps their choice.
"""

from __future__ import annotations

import atexit
import os
import secrets
import shutil
import tempfile
from pathlib import Path

from cast_rllib.ray_reaper import watch

AUTH_MODE_VAR = "RAY_AUTH_MODE"
TOKEN_PATH_VAR = "RAY_AUTH_TOKEN_PATH"


def ensure_ray(address: str | None = None) -> None:
    """Connect to ``address`` (a running cluster), or start a local Ray without its dashboard
    and with token authentication, unless this process is already connected (a Tune trial, a
    user's own ``ray.init``, an RLlib algorithm that started Ray). Ray's workers import what
    the driver's script directory and working directory hold, so a user's own decomposer
    module there unpickles in the fit worker too."""
    import ray

    if ray.is_initialized():
        return
    if address:
        ray.init(address=address)
    else:
        _require_local_token()
        # the same agent order in every worker (decision "hash-seed"); a user's value stays
        os.environ.setdefault("PYTHONHASHSEED", "0")
        ray.init(include_dashboard=False)
        watch(os.getpid())  # a killed driver leaves no Ray agent behind


def _require_local_token() -> None:
    """Turn on token authentication for the Ray about to start here, unless the user chose an
    auth mode; the token file is removed when this process exits."""
    if os.environ.get(AUTH_MODE_VAR):
        return
    folder = Path(tempfile.mkdtemp(prefix="cast-rllib-ray-"))  # mode 0700
    path = folder / "auth_token"
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as handle:
        handle.write(secrets.token_hex(32))
    os.environ[AUTH_MODE_VAR] = "token"
    os.environ[TOKEN_PATH_VAR] = str(path)
    atexit.register(shutil.rmtree, folder, ignore_errors=True)
