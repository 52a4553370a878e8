"""The assist settings a run uses, as its spec carries them (`service.campaign.RunSpec.assist`).

The same three values as the ``FLEETSAFE_ASSIST_*`` settings of `service.assist_config` (same
names, same accepted ranges), every one given: a run's spec says what it ran with, whatever
the environment of the process that executes it. This module imports only pydantic, so that
the run spec (and the service and API that use it) do not import the simulation.
"""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

ActivationFactor = Annotated[float, Field(ge=0.1, le=2.0)]
"""Activation level as a fraction of mu g [-]; accepted 0.1 to 2.0."""
LateralMargin = Annotated[float, Field(ge=0.0, le=2.0)]
"""LACA clearance beyond w/2 in traffic runs [m]; accepted 0 to 2."""


class AssistValues(BaseModel):
    """What the assist does in one run (see `service.assist_config` for each field)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    auto_avoidance: bool
    """Run the automatic avoidance law on equipped vehicles (variants auto and guided)."""
    activation_factor: ActivationFactor
    """Activation level as a fraction of mu g [-]."""
    lateral_margin_m: LateralMargin
    """LACA clearance beyond w/2 [m]."""
