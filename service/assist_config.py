"""Assist configuration: read from the environment by the process that submits runs.

These settings change what the assist does in every run a process submits (the service,
`fleetsafe campaign run`, `fleetsafe regress`, `fleetsafe run`):

- ``FLEETSAFE_ASSIST_AUTO_AVOIDANCE`` (default true): false disables the automatic
  brake-and-steer avoidance of the ``auto`` and ``guided`` variants (guidance stays on). A
  deliberately degraded assist, used by the regression tests and for what-if studies.
- ``FLEETSAFE_ASSIST_ACTIVATION_FACTOR`` (default 0.95, accepted 0.1 to 2.0): the activation
  level as a fraction of mu g (the report's experiments use 0.95).
- ``FLEETSAFE_ASSIST_LATERAL_MARGIN_M`` (default 0.3, accepted 0 to 2): LACA's clearance beyond
  w/2 in traffic runs [m].

Every run's spec carries the values it uses (`service.campaign.RunSpec.assist`, see
`service.assist_values`): `service.runner.submit_campaign` records the submitting process's
in each run of a campaign when it is created (the service's for a campaign posted to the
API), so the runs of one campaign all use the same values, also when they run again after a
restart under other settings. A run spec without them (stored before they were recorded, or
built by hand) gets those of the process that hands it to an executor
(`service.campaign.LocalExecutor`, `DaskExecutor`). The environment of the process that
executes a run never counts: a Dask worker started with other ``FLEETSAFE_ASSIST_*`` values,
or none, gives the same results as a local worker. A campaign's results depend on them, so
`fleetsafe regress` records them with every baseline. The service and `fleetsafe campaign
run` check them at start (`service.settings.load_settings`): a bad value stops the start (exit
code 2) instead of failing every run.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from pydantic import ValidationError
from pydantic_settings import BaseSettings, SettingsConfigDict

from assist.avoidance import AvoidanceParams
from assist.threat import ThreatParams
from service.assist_values import (
    TRAFFIC_LATERAL_MARGIN_M,
    ActivationFactor,
    AssistValues,
    LateralMargin,
)

_EXPERIMENTS = AvoidanceParams.experiments()


class AssistSettingsError(ValueError):
    """An invalid FLEETSAFE_ASSIST_* variable; the message names it and the accepted range."""


class AssistSettings(BaseSettings):
    """Assist tuning of the runs this process submits (see the module docstring)."""

    model_config = SettingsConfigDict(env_prefix="FLEETSAFE_ASSIST_", extra="ignore", frozen=True)

    auto_avoidance: bool = True
    """Run the automatic avoidance law on equipped vehicles (variants auto and guided)."""
    activation_factor: ActivationFactor = _EXPERIMENTS.activation_factor
    """Activation level as a fraction of mu g [-] (default: the report's experiments)."""
    lateral_margin_m: LateralMargin = TRAFFIC_LATERAL_MARGIN_M
    """LACA clearance beyond w/2 [m] (default: `service.assist_values.TRAFFIC_LATERAL_MARGIN_M`)."""


def _problems(exc: ValidationError) -> list[str]:
    from service.settings import error_lines

    return error_lines(exc, AssistSettings, "FLEETSAFE_ASSIST_")


def load_assist_settings() -> AssistSettings:
    """The FLEETSAFE_ASSIST_* settings of this process; AssistSettingsError when invalid (its
    message names each bad variable and its accepted range)."""
    try:
        return AssistSettings()
    except ValidationError as exc:
        raise AssistSettingsError("invalid assist settings: " + "; ".join(_problems(exc))) from None


def assist_settings_problems() -> list[str]:
    """What is wrong with the FLEETSAFE_ASSIST_* settings of this process: one "VARIABLE: why
    (accepted: range)" each; empty when they are valid."""
    try:
        AssistSettings()
    except ValidationError as exc:
        return _problems(exc)
    return []


def submitter_assist() -> AssistValues:
    """This process's FLEETSAFE_ASSIST_* settings as a run's spec carries them
    (`service.campaign.RunSpec.assist`); AssistSettingsError when invalid."""
    return AssistValues(**load_assist_settings().model_dump())


def run_config_overrides(settings: AssistSettings | AssistValues | None = None) -> dict[str, Any]:
    """Keyword arguments of `service.traffic.RunConfig` that apply these settings (default:
    this process's)."""
    s = settings or load_assist_settings()
    return {
        "auto_avoidance": s.auto_avoidance,
        "avoidance": dataclasses.replace(_EXPERIMENTS, activation_factor=s.activation_factor),
        "threat": ThreatParams(lateral_margin_m=s.lateral_margin_m),
    }
