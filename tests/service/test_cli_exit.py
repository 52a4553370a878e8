"""The command line's processes leave without walking their objects: `fleetsafe` (the console
script and ``python -m service.cli``) and the warm run process freeze what is alive at the end
(`gc.freeze`), which took the exit of a `campaign run` from ~0.4 s to ~0.05 s."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _child(code: str) -> list[str]:
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    return out.stdout.split()


def test_the_console_script_freezes_what_is_alive_and_keeps_the_commands_exit_code() -> None:
    frozen, code, sentinel_frozen = _child(
        "import gc, sys, contextlib, io\n"
        "from service import cli\n"
        "sys.argv = ['fleetsafe', 'scenarios']\n"
        "keep = [object()]\n"
        "with contextlib.redirect_stdout(io.StringIO()):\n"
        "    code = cli.entry()\n"
        "print(gc.get_freeze_count(), code, any(o is keep for o in gc.get_objects()))\n"
    )
    # Everything the command left alive (its modules included) is out of the collector's
    # generations; `main` alone freezes nothing (the tests call it in their own process).
    assert int(frozen) > 10_000
    assert code == "0"
    assert sentinel_frozen == "False"
    (unfrozen,) = _child(
        "import gc, sys, contextlib, io\n"
        "from service import cli\n"
        "with contextlib.redirect_stdout(io.StringIO()):\n"
        "    cli.main(['scenarios'])\n"
        "print(gc.get_freeze_count())\n"
    )
    assert unfrozen == "0"


def test_the_installed_fleetsafe_command_is_the_freezing_entry() -> None:
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    assert scripts["fleetsafe"] == "service.cli:entry"
