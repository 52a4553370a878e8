"""What produces results: package versions, the commit of this source tree, assist settings.

`fleetsafe regress` records `code_versions()` with every baseline, the service reports it in
``GET /health`` (so a regression over HTTP records the service's), and the benchmark harness
reads package versions through `dist_version`.
"""

from __future__ import annotations

import platform
import subprocess
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent


def dist_version(dist: str) -> str:
    """The installed version of a distribution, or "unknown"."""
    try:
        return version(dist)
    except PackageNotFoundError:
        return "unknown"


def _git(*args: str) -> str | None:
    try:
        out = subprocess.run(
            ["git", *args], cwd=ROOT, capture_output=True, text=True, timeout=10, check=True
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip()


def assist_record() -> Any:
    """The FLEETSAFE_ASSIST_* settings of this process as a provenance record holds them (what
    the runs of the campaigns it creates record and use), or "invalid: why"."""
    from service.assist_config import AssistSettingsError, load_assist_settings

    try:
        return load_assist_settings().model_dump()
    except AssistSettingsError as exc:
        return f"invalid: {exc}"


def code_versions() -> dict[str, Any]:
    """fleetsafe, SUMO and libsumo versions, commit and whether the tree is dirty, Python, and
    this process's assist settings (`assist_record`)."""
    status = _git("status", "--porcelain", "--untracked-files=no")
    return {
        "fleetsafe": dist_version("fleetsafe"),
        "sumo": dist_version("eclipse-sumo"),
        "libsumo": dist_version("libsumo"),
        "commit": _git("rev-parse", "HEAD") or "unknown",
        "dirty": bool(status) if status is not None else None,
        "python": platform.python_version(),
        "assist": assist_record(),
    }
