"""Physical constants and the report's fixed levels."""

from __future__ import annotations

G_MPS2 = 9.8
"""Gravitational acceleration [m/s^2] (the report's 0.2 G = 1.96 m/s^2)."""

DEFAULT_CAP_MPS2 = 10.0
"""Cap on reported DCA and |LACA| [m/s^2] (the report caps both at 10 m/s^2)."""

POTENTIAL_DECEL_MPS2 = 0.6 * G_MPS2
"""Leader deceleration assumed by PDCA [m/s^2] (0.6 G = 5.88 m/s^2)."""

DEFAULT_DELAY_S = 0.01
"""Default braking and steering delays T_D,a and T_L,a [s] (the report's numerical study)."""
