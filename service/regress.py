"""`fleetsafe regress`: the nightly regression of fleet scenarios against a baseline."""

from __future__ import annotations

import argparse
from typing import Any


def add_parser(sub: Any) -> None:
    """Register `fleetsafe regress` on the top-level subparsers."""
    p = sub.add_parser("regress", help="re-run a regression suite against a baseline")
    p.set_defaults(func=_cmd_regress)


def _cmd_regress(args: argparse.Namespace) -> int:
    raise NotImplementedError
