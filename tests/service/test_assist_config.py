"""FLEETSAFE_ASSIST_* settings: the defaults are the traffic runs' own, bad values are named, and
a run's spec carries the submitter's values."""

from __future__ import annotations

import dataclasses
import json

import pytest
from pydantic import ValidationError

from service.assist_config import AssistSettingsError, load_assist_settings, run_config_overrides
from service.campaign import RunSpec, with_assist
from service.traffic import RunConfig

RUN = {"scenario": "motorway-hazards", "penetration_rate": 0.5, "mu": 0.8, "variant": "auto",
       "seed": 1}  # fmt: skip


def test_the_default_settings_reproduce_the_run_config_defaults(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    for var in ("AUTO_AVOIDANCE", "ACTIVATION_FACTOR", "LATERAL_MARGIN_M"):
        monkeypatch.delenv(f"FLEETSAFE_ASSIST_{var}", raising=False)
    defaults = {
        f.name: f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
        for f in dataclasses.fields(RunConfig)
    }
    overrides = run_config_overrides()
    assert overrides == {k: defaults[k] for k in overrides}


def test_settings_change_what_the_runs_get(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("FLEETSAFE_ASSIST_AUTO_AVOIDANCE", "false")
    monkeypatch.setenv("FLEETSAFE_ASSIST_ACTIVATION_FACTOR", "1.2")
    monkeypatch.setenv("FLEETSAFE_ASSIST_LATERAL_MARGIN_M", "0")
    o = run_config_overrides()
    assert o["auto_avoidance"] is False
    assert o["avoidance"].activation_factor == 1.2
    assert o["threat"].lateral_margin_m == 0.0


@pytest.mark.parametrize(
    ("var", "value"),
    [("ACTIVATION_FACTOR", "7"), ("LATERAL_MARGIN_M", "-1"), ("AUTO_AVOIDANCE", "maybe")],
)
def test_bad_values_name_the_variable(
    monkeypatch: pytest.MonkeyPatch, var: str, value: str
) -> None:
    monkeypatch.setenv(f"FLEETSAFE_ASSIST_{var}", value)
    with pytest.raises(AssistSettingsError, match=f"FLEETSAFE_ASSIST_{var}"):
        load_assist_settings()


def test_a_run_spec_carries_the_submitters_settings_whatever_the_runner_has(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setenv("FLEETSAFE_ASSIST_AUTO_AVOIDANCE", "false")
    monkeypatch.setenv("FLEETSAFE_ASSIST_ACTIVATION_FACTOR", "1.2")
    spec = with_assist(dict(RUN))  # the submitting process
    assert json.loads(json.dumps(spec)) == spec  # plain data, as a job line or a Dask argument
    # The process that runs it has other values, or none.
    monkeypatch.setenv("FLEETSAFE_ASSIST_ACTIVATION_FACTOR", "0.5")
    monkeypatch.setenv("FLEETSAFE_ASSIST_LATERAL_MARGIN_M", "1.5")
    assert with_assist(spec) is spec  # a spec's own settings are kept
    o = run_config_overrides(RunSpec.model_validate(spec).assist)
    assert o["auto_avoidance"] is False
    assert o["avoidance"].activation_factor == 1.2
    assert o["threat"].lateral_margin_m == 0.3  # the submitter's default, not the 1.5 here


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"activation_factor": 7.0}, r"assist\.activation_factor\n.*less than or equal to 2"),
        ({"lateral_margin_m": -0.1}, r"assist\.lateral_margin_m\n.*greater than or equal to 0"),
        ({"speed_mps": 3.0}, r"assist\.speed_mps\n.*Extra inputs"),
    ],
)
def test_a_bad_assist_in_a_run_spec_names_the_field(change: dict, message: str) -> None:
    spec = with_assist(dict(RUN))
    spec["assist"] = {**spec["assist"], **change}
    with pytest.raises(ValidationError, match=message):
        RunSpec.model_validate(spec)


def test_a_run_spec_missing_an_assist_field_is_refused_not_filled_from_the_environment(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setenv("FLEETSAFE_ASSIST_LATERAL_MARGIN_M", "1.5")
    spec = with_assist(dict(RUN))
    del spec["assist"]["lateral_margin_m"]
    with pytest.raises(ValidationError, match=r"assist\.lateral_margin_m\n.*Field required"):
        RunSpec.model_validate(spec)
