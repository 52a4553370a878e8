"""The figures: drawn without pyplot (its global state is shared by the REST API's request
threads), and the same picture whichever thread draws it, however many draw at once."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pandas as pd

from service.plots import campaign_figure

ROOT = Path(__file__).resolve().parents[2]
PNG = b"\x89PNG\r\n\x1a\n"


def statistics_table(scale: float = 1.0) -> pd.DataFrame:
    """A campaign statistics table of two variants over three penetration rates."""
    rows = []
    for variant, base in (("auto", 0.6), ("guided", 0.5)):
        for p in (0.0, 0.5, 1.0):
            rate = scale * base * (1.0 - 0.4 * p)
            rows.append(
                {"scenario": "motorway-hazards", "variant": variant, "mu": 0.8,
                 "penetration_rate": p, "collision_rate": rate,
                 "collision_rate_ci_low": 0.7 * rate, "collision_rate_ci_high": 1.4 * rate,
                 "utilisation_mean": 0.3 + 0.1 * p, "utilisation_p95": 0.6 + 0.2 * p}
            )  # fmt: skip
    return pd.DataFrame(rows)


def test_the_figures_are_drawn_without_pyplot(tmp_path: Path) -> None:
    # A fresh interpreter: this test process may have pyplot loaded by other tests.
    code = textwrap.dedent(
        f"""
        import sys
        from pathlib import Path
        import numpy as np, pandas as pd
        sys.path.insert(0, {str(ROOT)!r})
        sys.path.insert(0, {str(Path(__file__).parent)!r})
        from test_plots import statistics_table
        from service.plots import campaign_figure, numerical_study_figure
        from service.regress import plot_history
        out = Path({str(tmp_path)!r})
        campaign_figure(statistics_table(), out / "campaign.png", title="c")
        t = np.linspace(0.0, 6.0, 61)
        ts = pd.DataFrame({{name: np.sin(t + k) for k, name in enumerate(
            ("xf_m", "xp_m", "yf_m", "yp_m", "dca_mps2", "pdca_mps2", "laca_right_mps2",
             "laca_left_mps2", "ax_mps2", "ay_mps2", "utilisation"))}})
        ts["time_s"] = t
        summary = {{"mu": 0.8, "vehicle_model": "bicycle", "activation_rule": "odca",
                    "activation_time_s": 5.2, "pass_time_s": 5.9}}
        numerical_study_figure(ts, summary, out / "study.png")
        records = [{{"time": "2026-12-0{{}}".format(i), "commit": "abc{{}}".format(i),
                     "metrics": {{"case": {{"auto/0.8/1": {{"collision_rate": 0.1 * i}}}}}}}}
                   for i in range(1, 4)]
        plot_history(records, out / "history")
        print("pyplot" if "matplotlib.pyplot" in sys.modules else "no pyplot")
        """
    )
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.strip() == "no pyplot"
    for png in ("campaign.png", "study.png", "history/history-case.png"):
        data = (tmp_path / png).read_bytes()
        assert data[:8] == PNG and len(data) > 10_000, png


def test_threads_drawing_at_once_each_get_their_own_picture(tmp_path: Path) -> None:
    # Two different tables, drawn alone first, then 16 times at once from 8 threads (as
    # concurrent plot requests to the API are): every drawing equals its table's own.
    tables = {"a": statistics_table(1.0), "b": statistics_table(0.5)}
    alone = {
        k: campaign_figure(t, tmp_path / f"alone-{k}.png", title=k).read_bytes()
        for k, t in tables.items()
    }
    assert alone["a"] != alone["b"] and all(v[:8] == PNG for v in alone.values())

    def draw(i: int) -> tuple[str, bytes]:
        k = "ab"[i % 2]
        return k, campaign_figure(tables[k], tmp_path / f"{i}.png", title=k).read_bytes()

    with ThreadPoolExecutor(8) as pool:
        got = list(pool.map(draw, range(16)))
    assert all(data == alone[k] for k, data in got)
    assert np.unique([k for k, _ in got]).tolist() == ["a", "b"]
