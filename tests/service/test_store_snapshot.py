"""`Store.campaign_snapshot`: the campaign, its run table and its event table from one read.

A run that another connection finishes while the results are being read must be in all three
or in none. Each test finishes a run from another thread in the middle of the read (a hook on
the store's table-reading steps) on a real SQLite store.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest
from fastapi import HTTPException

from api.app import _campaign_results
from service.stats import campaign_statistics
from service.store import Store

STEPS = ("_run_table", "_event_table")  # the reads a run can finish before


def _spec(seed: int) -> dict[str, Any]:
    return {"scenario": "motorway", "variant": "off", "mu": 0.8, "penetration_rate": 0.0,
            "seed": seed}  # fmt: skip


def _summary(seed: int, **kw: Any) -> dict[str, Any]:
    row: dict[str, Any] = {
        **_spec(seed), "hazards": 10, "responders": 1, "collisions": 2, "collisions_rear_end": 2,
        "collisions_side_swipe": 0, "collisions_secondary": 0, "auto_activations": 0,
        "guidance_activations": 0, "utilisation_max": 0.9, "utilisation_mean": 0.3,
        "workload_max": 1.0, "odca_max": 5.0, "laca_max": 2.0, "ttc_p5_s": 2.0,
        "conflict_share": 0.0, "vehicle_km": 100.0,
    }  # fmt: skip
    row.update(kw)
    return row


def _event(seed: int, **kw: Any) -> dict[str, Any]:
    row: dict[str, Any] = {
        **_spec(seed), "collision": False, "utilisation_max": 0.5, "utilisation_mean": 0.2,
        "workload_max": 1.0, "workload_mean": 0.5, "odca_max_mps2": 4.0, "laca_max_mps2": 1.0,
        "auto_activations": 0, "guidance_activations": 0, "conflict_share": 0.0, "samples": 10,
    }  # fmt: skip
    row.update(kw)
    return row


@pytest.fixture
def store(tmp_path: Path) -> Iterator[Store]:
    s = Store(tmp_path / "data")
    yield s
    s.close()


@pytest.fixture
def campaign(store: Store) -> tuple[str, int, int]:
    """A campaign with run 1 done and run 2 running: (campaign id, run 1's id, run 2's id)."""
    cid = store.create_campaign(name="c", spec={}, runs=[("k1", _spec(1)), ("k2", _spec(2))])
    r1, r2 = store.claim_runs(limit=2)
    assert store.finish_run(r1["id"], summary=_summary(1), events=[_event(1)])
    return cid, int(r1["id"]), int(r2["id"])


def _finish_before(
    monkeypatch: pytest.MonkeyPatch, store: Store, step: str, run_id: int
) -> list[bool]:
    """Make another thread (its own connection) finish ``run_id`` just before ``step`` reads.

    Returns a list that gets True once that finish has committed (so a test can check that the
    run really finished mid-read, not before or after).
    """
    done: list[bool] = []
    original: Callable[..., Any] = getattr(store, step)

    def finish() -> None:
        ok = store.finish_run(
            run_id,
            summary=_summary(2, hazards=10, collisions=9),
            events=[_event(2, utilisation_max=1.0, utilisation_mean=0.9, samples=1000)] * 3,
        )
        done.append(ok)

    def hooked(*args: Any, **kwargs: Any) -> Any:
        if not done:
            t = threading.Thread(target=finish)
            t.start()
            t.join(timeout=30)
            assert done == [True], "the other connection could not finish the run mid-read"
        return original(*args, **kwargs)

    monkeypatch.setattr(store, step, hooked)
    return done


def _ids(frame: Any) -> set[int]:
    return {int(i) for i in frame["run_id"]} if len(frame) else set()


@pytest.mark.parametrize("step", STEPS)
def test_snapshot_agrees_when_a_run_finishes_during_the_read(
    store: Store, campaign: tuple[str, int, int], monkeypatch: pytest.MonkeyPatch, step: str
) -> None:
    cid, r1, r2 = campaign
    done = _finish_before(monkeypatch, store, step, r2)
    c, runs, events = store.campaign_snapshot(cid)
    assert done == [True]  # the run did commit in the middle of the snapshot
    assert c is not None
    # One snapshot: the run finished mid-read is in none of the three.
    assert _ids(runs) == _ids(events) == {r1}
    assert c["counts"]["done"] == len(runs) == 1
    assert c["counts"]["running"] == 1
    assert c["status"] == "running"
    # The next snapshot has it everywhere.
    c, runs, events = store.campaign_snapshot(cid)
    assert c is not None
    assert _ids(runs) == _ids(events) == {r1, r2}
    assert c["counts"]["done"] == len(runs) == 2
    assert c["status"] == "done"
    assert len(events) == 4


@pytest.mark.parametrize("step", STEPS)
def test_separate_reads_mix_a_run_finishing_between_them(
    store: Store, campaign: tuple[str, int, int], monkeypatch: pytest.MonkeyPatch, step: str
) -> None:
    """The old results path (three separate reads) under the same hook: the reads disagree.

    This is what the snapshot test above would see without one read transaction, so that
    test's assertions fail on the two-read code.
    """
    cid, r1, r2 = campaign
    done = _finish_before(monkeypatch, store, step, r2)
    c = store.get_campaign(cid)
    runs = store.campaign_run_table(cid)
    events = store.campaign_event_table(cid)
    assert done == [True]
    assert c is not None
    if step == "_run_table":  # finished after the campaign's counts, before the run table
        assert c["counts"]["done"] == 1 and _ids(runs) == _ids(events) == {r1, r2}
    else:  # finished after the run table, before the event table
        assert _ids(runs) == {r1} and _ids(events) == {r1, r2}


@pytest.mark.parametrize("step", STEPS)
def test_results_table_of_the_api_comes_from_one_snapshot(
    store: Store, campaign: tuple[str, int, int], monkeypatch: pytest.MonkeyPatch, step: str
) -> None:
    """What /campaigns/{id}/results (JSON, CSV, Parquet) and the plot build their output from."""
    cid, _r1, r2 = campaign
    state = SimpleNamespace(store=store)
    consistent = campaign_statistics(*store.campaign_snapshot(cid)[1:])  # run 1 only
    done = _finish_before(monkeypatch, store, step, r2)
    c, table = _campaign_results(state, cid)  # type: ignore[arg-type]
    assert done == [True]
    assert c["counts"]["done"] == int(table["runs"].sum()) == 1
    cols = ["runs", "hazards", "responders", "collisions", "collision_rate", "utilisation_max",
            "utilisation_p50", "utilisation_mean"]  # fmt: skip
    assert table[cols].to_dict("records") == consistent[cols].to_dict("records")
    assert table["utilisation_mean"].iloc[0] == pytest.approx(0.2)  # mixed: about 0.9

    c, table = _campaign_results(state, cid)  # type: ignore[arg-type]
    assert c["counts"]["done"] == int(table["runs"].sum()) == 2
    assert table["responders"].iloc[0] == 2


def test_snapshot_of_an_unknown_campaign(store: Store) -> None:
    c, runs, events = store.campaign_snapshot("0123456789abcdef0123456789abcdef")
    assert c is None
    assert len(runs) == len(events) == 0
    assert list(runs.columns) == list(events.columns) == ["run_id", "key"]
    with pytest.raises(HTTPException) as err:
        _campaign_results(SimpleNamespace(store=store), "0" * 32)  # type: ignore[arg-type]
    assert err.value.status_code == 404
