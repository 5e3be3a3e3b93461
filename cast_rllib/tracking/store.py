"""Where MLflow data lives: the default embedded store (sqlite file + artifact folder)."""

from __future__ import annotations

import os
import subprocess
from dataclasses import dataclass
from pathlib import Path

DEFAULT_DB = "mlflow.db"
DEFAULT_ARTIFACTS = "mlartifacts"


@dataclass(frozen=True)
class TrackingStore:
    """An MLflow tracking URI plus the artifact root for experiments created there (for an
    sqlite file: ``mlartifacts/`` beside it; a server keeps its own)."""

    uri: str
    artifact_root: str | None = None

    @classmethod
    def resolve(cls, uri: str | None, workdir: str | Path = ".") -> "TrackingStore":
        """``uri`` as given, or the embedded default under ``workdir``."""
        if uri:
            if uri.startswith("file:") or "://" not in uri and not uri.startswith("sqlite:"):
                raise ValueError(
                    f"MLflow tracking URI {uri!r}: MLflow 3.18 rejects plain file stores; use "
                    "sqlite:////abs/path/mlflow.db or an http(s):// tracking server")
            if uri.startswith("sqlite:///"):  # artifacts next to the file, as by default
                folder = Path(uri[len("sqlite:///"):]).resolve().parent
                return cls(uri=uri, artifact_root=(folder / DEFAULT_ARTIFACTS).as_uri())
            return cls(uri=uri)
        root = Path(workdir).resolve()
        root.mkdir(parents=True, exist_ok=True)
        return cls(uri=f"sqlite:///{root / DEFAULT_DB}",
                   artifact_root=(root / DEFAULT_ARTIFACTS).as_uri())

    def check_reachable(self) -> None:
        """Raise ``ValueError`` with the URI if the store cannot be read (e.g. a missing file)."""
        if self.uri.startswith("sqlite:///"):
            path = Path(self.uri[len("sqlite:///"):])
            if not path.exists():
                raise ValueError(f"MLflow store {self.uri!r} does not exist (no file {path})")
        if self.uri.startswith(("http://", "https://")):
            _check_server(self.uri)
        from mlflow.tracking import MlflowClient

        try:
            MlflowClient(self.uri).search_experiments(max_results=1)
        except Exception as err:  # noqa: BLE001 - report any backend failure with the URI
            raise ValueError(f"MLflow store {self.uri!r} is not reachable: {err}") from None

    def check_writable(self) -> None:
        """Raise ``ValueError`` with the URI if runs could not be written there: an sqlite
        file in a folder that is missing or not writable, a server that does not answer."""
        if self.uri.startswith("sqlite:///"):
            path = Path(self.uri[len("sqlite:///"):])
            folder = path.parent
            if not folder.is_dir() or not os.access(folder, os.W_OK) or (
                    path.exists() and not os.access(path, os.W_OK)):
                raise ValueError(f"MLflow store {self.uri!r} is not writable (folder {folder} "
                                 "missing or read-only)")
        elif self.uri.startswith(("http://", "https://")):
            _check_server(self.uri)

    def experiment_id(self, client, name: str) -> str:
        """The id of experiment ``name`` in this store, created (with ``artifact_root``) if
        missing."""
        exp = client.get_experiment_by_name(name)
        if exp is not None:
            return exp.experiment_id
        return client.create_experiment(name, artifact_location=self.artifact_root)

    def trial_run_count(self, experiment: str) -> int:
        """Trial runs already tracked under ``experiment`` (0 if there is no such one)."""
        from mlflow.tracking import MlflowClient

        if self.uri.startswith("sqlite:///") and not Path(self.uri[len("sqlite:///"):]).exists():
            return 0
        client = MlflowClient(self.uri)
        exp = client.get_experiment_by_name(experiment)
        if exp is None:
            return 0
        return len(client.search_runs([exp.experiment_id], filter_string="tags.trial_id != ''",
                                      max_results=50_000))


def _check_server(uri: str, timeout: float = 5.0) -> None:
    """A quick ``/health`` probe (MLflow's own client retries for minutes before failing)."""
    import urllib.error
    import urllib.request

    try:
        urllib.request.urlopen(uri.rstrip("/") + "/health", timeout=timeout).read()
    except (urllib.error.URLError, OSError) as err:
        raise ValueError(f"MLflow tracking server {uri!r} is not reachable: {err}") from None


def git_commit(cwd: str | Path | None = None) -> str:
    """The current git commit of the project (``unknown`` outside a checkout)."""
    env_commit = os.environ.get("CAST_RLLIB_GIT_COMMIT")
    if env_commit:
        return env_commit
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                             cwd=cwd or Path(__file__).resolve().parent, timeout=10)
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"
