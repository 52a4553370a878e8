"""fleetsafe.assist: the collision-avoidance assist, in pure numpy.

Threat indices (DCA / ODCA / PDCA, LACA right and left, TTC, time headway), the tyre friction
circle, the automatic brake-and-steer avoidance law, haptic steering guidance with pseudo-power
conflict detection, vehicle models for an intervening ego and a human driver model.

Conventions (../shared/SPEC.md): SI units, g = 9.8 m/s^2, x forward, y lateral with left
positive; the ego reference point is the centre of its front end, the leader's the centre of its
rear end; relative quantities are ego minus leader (xr = xf - xp < 0 while following).
Every function takes arrays of shape (n,) or scalars and never loops over vehicles in Python.
Nothing in this package does I/O or imports SUMO, Zenoh or HTTP code.
"""

from assist.constants import DEFAULT_CAP_MPS2, G_MPS2, POTENTIAL_DECEL_MPS2
from assist.threat import ThreatIndices, ThreatParams, compute_threat, dca, laca, pdca, thw, ttc

__all__ = [
    "DEFAULT_CAP_MPS2",
    "G_MPS2",
    "POTENTIAL_DECEL_MPS2",
    "ThreatIndices",
    "ThreatParams",
    "compute_threat",
    "dca",
    "laca",
    "pdca",
    "thw",
    "ttc",
]
