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

TRAFFIC_LATERAL_MARGIN_M = 0.3
"""LACA clearance beyond w/2 in traffic runs [m] (the default of `service.traffic.RunConfig`
and of ``FLEETSAFE_ASSIST_LATERAL_MARGIN_M``). The report's formula (margin 0) brings the
front-end centres exactly w/2 apart as the ego's front passes the leader's rear: a graze, and
with the yawed bicycle-model body the rear quarter then clips the leader (in study 1 at 50 km/h
every intervention ended in a side-swipe). 0.3 m is room for the body's yaw at avoidance
speeds; RunConfig(threat=ThreatParams()) restores the report's formula."""


class AssistValues(BaseModel):
    """What the assist does in one run (see `service.assist_config` for each field)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    auto_avoidance: bool
    """Run the automatic avoidance law on equipped vehicles (variants auto and guided)."""
    activation_factor: ActivationFactor
    """Activation level as a fraction of mu g [-]."""
    lateral_margin_m: LateralMargin
    """LACA clearance beyond w/2 [m]."""
