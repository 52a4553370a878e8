"""SUMO road networks of fleetsafe: plain-XML sources and their built ``.net.xml`` files.

Typical use::

    from sumo_nets import network_path

    net = network_path("motorway3")  # committed net file, rebuilt first if stale

See ``sumo_nets/README.md`` for the networks, their edge ids and routes.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from sumo_nets.build import (
        NETS_DIR,
        NETWORKS,
        NetconvertError,
        build_network,
        find_netconvert,
        network_path,
    )

__all__ = [
    "NETS_DIR",
    "NETWORKS",
    "NetconvertError",
    "build_network",
    "find_netconvert",
    "network_path",
]


def __getattr__(name: str) -> Any:
    """Load the build module lazily, so ``python -m sumo_nets.build`` runs it only once."""
    if name in __all__:
        return getattr(importlib.import_module("sumo_nets.build"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
