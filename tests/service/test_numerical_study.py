"""The report's numerical study, end to end through the CLI and the study function."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from service.studies.numerical import NumericalStudy, VehicleModel, run_numerical_study

HALF_W = 1.8  # (wf + wp) / 2 [m]


@pytest.fixture(scope="module")
def cli_out(tmp_path_factory):
    out = tmp_path_factory.mktemp("numerical")
    proc = subprocess.run(
        [sys.executable, "-m", "service.cli", "paper", "numerical", "--out", str(out), "--json"],
        capture_output=True,
        text=True,
        check=True,
    )
    return out, json.loads(proc.stdout)


def test_cli_writes_timeseries_figure_and_summary(cli_out):
    out, printed = cli_out
    summary = json.loads((out / "summary.json").read_text())
    assert summary == printed
    for key in (
        "activation_time_s",
        "pass_time_s",
        "pass_side",
        "yr_at_pass_m",
        "collision",
        "max_utilisation",
    ):
        assert key in summary
    ts = pd.read_csv(out / "timeseries.csv")
    for col in ("time_s", "xf_m", "xp_m", "xr_m", "yr_m", "dca_mps2", "odca_mps2", "pdca_mps2"):
        assert col in ts.columns
    for col in ("laca_right_mps2", "laca_left_mps2", "ax_mps2", "ay_mps2", "utilisation", "mode"):
        assert col in ts.columns
    png = (out / "figure.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000


def test_the_assist_steers_around_on_the_right_at_half_the_width_sum(cli_out):
    _, s = cli_out
    assert s["collision"] is False
    assert s["pass_side"] == "right"  # the leader is 1 m to the left of the ego
    # The LACA law brings the front-end centre to exactly -w/2 at the pass.
    assert abs(s["yr_at_pass_m"] + HALF_W) < 0.01
    # Activation happens after the leader's 0.6 G braking at 7.0 s, before the pass.
    assert 7.0 < s["activation_time_s"] < s["pass_time_s"]
    # With ax = 0 the avoidance stays well inside the friction circle.
    assert s["max_utilisation"] <= 1.0


def test_activation_is_when_dca_first_exceeds_mu_g():
    r = run_numerical_study()
    ts = r.timeseries
    first = ts.loc[ts["dca_mps2"] > 0.8 * 9.8, "time_s"].iloc[0]
    assert r.summary["activation_time_s"] == pytest.approx(first)
    auto = ts[ts["mode"].str.startswith("auto")]
    assert (auto["ax_cmd_mps2"] == 0.0).all()  # the driver's 0.5 G braking is overridden


def test_without_the_system_the_driver_crashes():
    r = run_numerical_study(NumericalStudy(system=False))  # the "w/o system" condition
    s = r.summary
    assert s["activation_time_s"] is None
    assert s["collision"] is True
    assert s["pass_time_s"] is None  # it never gets past: it hits the leader's rear
    assert s["impact_speed_mps"] > 1.0
    # The impact is a rear-end one: the ego front reaches the leader rear still 1 m to its right.
    last = r.timeseries.iloc[-1]
    assert last["xr_m"] >= 0.0 and abs(last["yr_m"] + 1.0) < 1e-9


def test_point_mass_and_bicycle_agree_and_steps_do_not_matter():
    base = run_numerical_study().summary
    pm = run_numerical_study(NumericalStudy(vehicle_model=VehicleModel.POINT_MASS)).summary
    fine = run_numerical_study(NumericalStudy(dt_s=0.002)).summary
    for other in (pm, fine):
        assert other["pass_side"] == "right" and other["collision"] is False
        assert abs(other["pass_time_s"] - base["pass_time_s"]) < 0.02
        assert abs(other["activation_time_s"] - base["activation_time_s"]) < 0.02
        assert abs(other["yr_at_pass_m"] + HALF_W) < 0.01


def test_study_is_deterministic():
    a = run_numerical_study().timeseries
    b = run_numerical_study().timeseries
    pd.testing.assert_frame_equal(a, b)
    assert np.isfinite(a["utilisation"]).all()


@pytest.mark.parametrize("mu", [1.0, 1.05, 1.1, 1.2])
def test_more_friction_never_makes_the_assist_fail(mu):
    # The indices are capped at 10 m/s^2 for reporting, below mu g from mu ~1.02; the law
    # decides on the uncapped ones, so it activates and passes as at mu 0.8 (a capped DCA
    # never reached mu g: no activation, a collision at 9.25 m/s).
    # LACA without margin passes exactly at w/2, so the pass is a graze by construction; at
    # mu 1.2 (utilisation 0.998) 0.01 s steps resolve its offset only to about one step's
    # lateral travel (13.6 mm of overlap at 0.01 s, 2.3 mm at 0.005 s, 2.4 mm at 0.002 s), more
    # than the 1 cm graze tolerance: the claim is checked at 0.005 s steps.
    r = run_numerical_study(NumericalStudy(mu=mu, dt_s=0.005))
    s = r.summary
    assert s["activation_time_s"] is not None
    assert s["collision"] is False and s["pass_side"] == "right"
    assert r.timeseries["dca_mps2"].max() <= 10.0  # still reported capped
