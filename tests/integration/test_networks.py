"""Integration tests of the SUMO road networks in ``sumo_nets/``.

For every network: netconvert rebuilds it from the plain-XML sources without warnings and the
result equals the committed ``.net.xml`` (up to netconvert's timestamp line); sumolib confirms
the documented lanes, lengths and routes; a short libsumo run shows traffic actually using it.
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import os
import shutil
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from sumo_nets import build

libsumo = pytest.importorskip("libsumo")
sumolib = pytest.importorskip("sumolib")

# Documented routes (see sumo_nets/README.md): route id -> edge ids.
ROUTES: dict[str, dict[str, list[str]]] = {
    "motorway3": {"main": ["main"]},
    "motorway2_onramp": {
        "main": ["mw_in", "accel", "mw_out"],
        "ramp": ["ramp", "accel", "mw_out"],
    },
    "arterial": {
        "eastbound": ["eb0", "eb1", "eb2", "eb3"],
        "westbound": ["wb3", "wb2", "wb1", "wb0"],
        "n1_s1": ["n1_in", "s1_out"],
        "s2_n2": ["s2_in", "n2_out"],
        "n3_s3": ["n3_in", "s3_out"],
        "n1_east": ["n1_in", "eb1", "eb2", "eb3"],
        "s3_west": ["s3_in", "wb2", "wb1", "wb0"],
    },
}


def _committed(name: str) -> Path:
    return build.NETS_DIR / name / f"{name}.net.xml"


def _netconvert_version(net: Path) -> str:
    """The ``Eclipse SUMO netconvert <version>`` tag from a net file's header."""
    with net.open(encoding="utf-8") as stream:
        for line in stream:
            if " by " in line and "netconvert" in line:
                return line.split(" by ", 1)[1].strip()
    return "unknown"


def _read_net(name: str) -> sumolib.net.Net:
    return sumolib.net.readNet(str(_committed(name)))


def _write_routes(path: Path, name: str, vehicles: list[tuple[str, str, float, str]]) -> Path:
    """Write a route file with the documented routes of *name* and the given vehicles.

    Each vehicle is ``(id, route id, depart time, extra XML attributes)``.
    """
    vtype = 'id="car" vClass="passenger" length="4.5" maxSpeed="40" speedFactor="1" speedDev="0"'
    lines = ["<routes>", f"    <vType {vtype}/>"]
    for route_id, edges in ROUTES[name].items():
        lines.append(f'    <route id="{route_id}" edges="{" ".join(edges)}"/>')
    for vehicle_id, route_id, depart, extra in sorted(vehicles, key=lambda item: item[2]):
        lines.append(
            f'    <vehicle id="{vehicle_id}" type="car" route="{route_id}" depart="{depart:.1f}"'
            f' departSpeed="max" {extra}/>'
        )
    lines.append("</routes>")
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


@contextlib.contextmanager
def _simulation(name: str, routes: Path) -> Iterator[None]:
    """Run the committed net of *name* in libsumo; always close the simulation."""
    try:
        libsumo.start(
            [
                "sumo",
                "--net-file",
                str(_committed(name)),
                "--route-files",
                str(routes),
                "--no-step-log",
                "true",
                "--duration-log.disable",
                "true",
                "--seed",
                "42",
                "--collision.action",
                "warn",
            ]
        )
        yield
    finally:
        libsumo.close()


@dataclasses.dataclass
class Trace:
    """What happened during :func:`_run`."""

    edges: dict[str, set[str]] = dataclasses.field(default_factory=dict)
    arrived: set[str] = dataclasses.field(default_factory=set)
    teleports: int = 0
    collisions: int = 0


def _run(seconds: float, observe: Callable[[], None] | None = None) -> Trace:
    """Step the running simulation for *seconds*, calling *observe* after every step."""
    trace = Trace()
    end = libsumo.simulation.getTime() + seconds
    while libsumo.simulation.getTime() < end:
        libsumo.simulationStep()
        for vehicle in libsumo.vehicle.getIDList():
            trace.edges.setdefault(vehicle, set()).add(libsumo.vehicle.getRoadID(vehicle))
        trace.arrived.update(libsumo.simulation.getArrivedIDList())
        trace.teleports += libsumo.simulation.getStartingTeleportNumber()
        trace.collisions += libsumo.simulation.getCollidingVehiclesNumber()
        if observe is not None:
            observe()
    return trace


# --------------------------------------------------------------------------------------------
# building


@pytest.mark.parametrize("name", build.NETWORKS)
def test_builds_from_sources(name: str, tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    """netconvert builds the network cleanly and reproduces the committed net file."""
    with caplog.at_level("WARNING", logger=build.logger.name):
        net = build.build_network(name, force=True, output_dir=tmp_path)
    assert net == tmp_path / f"{name}.net.xml"
    assert net.stat().st_size > 0
    assert not [record.getMessage() for record in caplog.records], "netconvert warnings"
    fresh, committed = _netconvert_version(net), _netconvert_version(_committed(name))
    if fresh != committed:
        pytest.skip(f"committed net is from {committed}, local netconvert is {fresh}")
    assert build.nets_equivalent(net, _committed(name)), (
        f"committed {name}.net.xml is out of date: run python -m sumo_nets.build {name}"
    )


def test_network_path_returns_committed_file() -> None:
    for name in build.NETWORKS:
        assert build.network_path(name) == _committed(name)
        assert _committed(name).is_file()


def test_unknown_network_is_rejected() -> None:
    with pytest.raises(ValueError, match="unknown network"):
        build.build_network("no_such_net")
    with pytest.raises(SystemExit):
        build.main(["no_such_net"])


def _copy_sources(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, name: str) -> Path:
    """Point the build module at a scratch copy of the sources of *name*."""
    nets_dir = tmp_path / "nets"
    shutil.copytree(build.NETS_DIR / name, nets_dir / name)
    (nets_dir / name / f"{name}.net.xml").unlink()
    monkeypatch.setattr(build, "NETS_DIR", nets_dir)
    return nets_dir / name


def test_rebuilds_only_when_stale(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    folder = _copy_sources(tmp_path, monkeypatch, "motorway3")
    assert build.is_stale("motorway3")
    net = build.build_network("motorway3")
    assert net == folder / "motorway3.net.xml"
    assert not build.is_stale("motorway3")
    newer = net.stat().st_mtime_ns + 5 * 10**9
    os.utime(folder / "motorway3.nod.xml", ns=(newer, newer))  # edit a source
    assert build.is_stale("motorway3")
    assert build.build_network("motorway3") == net
    assert not build.is_stale("motorway3")
    assert build.main(["motorway3"]) == 0


def test_netconvert_failure_is_reported(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    folder = _copy_sources(tmp_path, monkeypatch, "motorway3")
    edges = folder / "motorway3.edg.xml"
    edges.write_text(edges.read_text().replace('to="end"', 'to="nowhere"'), encoding="utf-8")
    with pytest.raises(build.NetconvertError, match="nowhere"):
        build.build_network("motorway3", force=True)
    assert not (folder / "motorway3.net.xml").exists()
    assert build.main(["motorway3", "--force"]) == 1
    assert "netconvert failed" in capsys.readouterr().err


# --------------------------------------------------------------------------------------------
# geometry and topology (sumolib)


@pytest.mark.parametrize("name", build.NETWORKS)
def test_documented_routes_are_connected(name: str) -> None:
    net = _read_net(name)
    for route_id, edges in ROUTES[name].items():
        for current, following in itertools.pairwise(edges):
            assert net.getEdge(following) in net.getEdge(current).getOutgoing(), (
                f"{name} route {route_id}: no connection {current} -> {following}"
            )


def test_motorway3_geometry() -> None:
    net = _read_net("motorway3")
    main = net.getEdge("main")
    assert main.getLaneNumber() == 3
    assert main.getLength() == pytest.approx(5000.0, abs=1.0)
    assert main.getSpeed() == pytest.approx(33.33)
    assert all(lane.getWidth() == pytest.approx(3.5) for lane in main.getLanes())
    assert [edge.getID() for edge in net.getEdges()] == ["main"]


def test_motorway2_onramp_geometry() -> None:
    net = _read_net("motorway2_onramp")
    lanes = {edge.getID(): edge.getLaneNumber() for edge in net.getEdges()}
    assert lanes == {"mw_in": 2, "ramp": 1, "accel": 3, "mw_out": 2}
    motorway = sum(net.getEdge(edge).getLength() for edge in ("mw_in", "accel", "mw_out"))
    assert motorway == pytest.approx(3000.0, abs=20.0)
    assert net.getEdge("accel").getLength() == pytest.approx(250.0, abs=5.0)
    assert net.getEdge("ramp").getLength() == pytest.approx(400.0, abs=10.0)
    assert net.getEdge("ramp").getSpeed() == pytest.approx(22.0)
    for edge in ("mw_in", "accel", "mw_out"):
        assert net.getEdge(edge).getSpeed() == pytest.approx(33.33)
    # the ramp feeds the acceleration lane, which ends without a successor
    ramp_targets = [conn.getToLane().getID() for conn in net.getLane("ramp_0").getOutgoing()]
    assert ramp_targets == ["accel_0"]
    assert net.getLane("accel_0").getOutgoing() == []
    mw_targets = {
        conn.getToLane().getID()
        for lane in net.getEdge("mw_in").getLanes()
        for conn in lane.getOutgoing()
    }
    assert mw_targets == {"accel_1", "accel_2"}


def test_arterial_geometry() -> None:
    net = _read_net("arterial")
    arterial = [f"eb{index}" for index in range(4)] + [f"wb{index}" for index in range(4)]
    for edge in arterial:
        assert net.getEdge(edge).getLaneNumber() == 2
        assert net.getEdge(edge).getSpeed() == pytest.approx(13.89)
    length = sum(net.getEdge(f"eb{index}").getLength() for index in range(4))
    assert length == pytest.approx(2000.0, abs=50.0)
    for junction in (1, 2, 3):
        for arm in ("n", "s"):
            for way in ("in", "out"):
                edge = net.getEdge(f"{arm}{junction}_{way}")
                assert edge.getLaneNumber() == 1
                assert 300.0 <= edge.getLength() <= 400.0
    signals = sorted(tls.getID() for tls in net.getTrafficLights())
    assert signals == ["j1", "j2", "j3"]
    xs = [net.getNode(node).getCoord()[0] for node in signals]
    assert [b - a for a, b in itertools.pairwise(xs)] == [500.0, 500.0]


# --------------------------------------------------------------------------------------------
# simulation (libsumo)


@pytest.mark.sumo
def test_motorway3_simulation(tmp_path: Path) -> None:
    vehicles = [(f"veh{lane}", "main", 0.0, f'departLane="{lane}"') for lane in range(3)]
    routes = _write_routes(tmp_path / "motorway3.rou.xml", "motorway3", vehicles)
    with _simulation("motorway3", routes):
        trace = _run(60.0)
        assert set(trace.edges) == {"veh0", "veh1", "veh2"}
        for vehicle in trace.edges:
            # entering at 33.33 m/s, a free vehicle covers about 2 km in 60 s
            assert libsumo.vehicle.getDistance(vehicle) > 1000.0
            assert libsumo.vehicle.getRoadID(vehicle) == "main"
    assert trace.collisions == 0
    assert trace.teleports == 0


@pytest.mark.sumo
def test_motorway2_onramp_simulation(tmp_path: Path) -> None:
    vehicles = [
        (
            f"main{index}",
            "main",
            2.0 * index,
            f'departLane="{index % 2}" departPos="800" arrivalPos="300"',
        )
        for index in range(6)
    ]
    vehicles += [
        (f"ramp{index}", "ramp", 4.0 * index, 'departLane="0" arrivalPos="300"')
        for index in range(3)
    ]
    routes = _write_routes(tmp_path / "onramp.rou.xml", "motorway2_onramp", vehicles)
    merged: set[str] = set()

    def observe() -> None:
        for vehicle in libsumo.vehicle.getIDList():
            if vehicle.startswith("ramp") and libsumo.vehicle.getLaneID(vehicle) == "accel_1":
                merged.add(vehicle)

    with _simulation("motorway2_onramp", routes):
        trace = _run(60.0, observe)
    ramp_vehicles = {vehicle for vehicle in trace.edges if vehicle.startswith("ramp")}
    assert ramp_vehicles == {"ramp0", "ramp1", "ramp2"}
    for vehicle in ramp_vehicles:
        assert {"ramp", "accel", "mw_out"} <= trace.edges[vehicle], trace.edges[vehicle]
    assert merged == ramp_vehicles  # left the acceleration lane before it ended
    assert trace.arrived == {vehicle for vehicle, *_ in vehicles}
    assert trace.collisions == 0
    assert trace.teleports == 0


@pytest.mark.sumo
def test_arterial_simulation(tmp_path: Path) -> None:
    vehicles = [
        ("east0", "eastbound", 0.0, 'departLane="best"'),
        ("east1", "eastbound", 20.0, 'departLane="best"'),
        ("west0", "westbound", 0.0, 'departLane="best"'),
        ("west1", "westbound", 20.0, 'departLane="best"'),
        ("cross1", "n1_s1", 0.0, ""),
        ("cross2", "s2_n2", 5.0, ""),
        ("cross3", "n3_s3", 10.0, ""),
        ("turn1", "n1_east", 15.0, ""),
        ("turn3", "s3_west", 15.0, ""),
    ]
    routes = _write_routes(tmp_path / "arterial.rou.xml", "arterial", vehicles)
    stopped_at_red: set[str] = set()

    def observe() -> None:
        for vehicle in libsumo.vehicle.getIDList():
            ahead = libsumo.vehicle.getNextTLS(vehicle)
            if ahead and libsumo.vehicle.getSpeed(vehicle) < 0.1:
                _, _, distance, state = ahead[0]
                if state in "rRyY" and distance < 15.0:
                    stopped_at_red.add(vehicle)

    with _simulation("arterial", routes):
        signals = libsumo.trafficlight.getIDList()
        assert len(signals) >= 3
        for tls in signals:
            (logic,) = libsumo.trafficlight.getAllProgramLogics(tls)
            cycle = sum(phase.duration for phase in logic.phases)
            assert 60.0 <= cycle <= 90.0
            links = libsumo.trafficlight.getControlledLinks(tls)
            green = [
                links[i][0][0] for i, signal in enumerate(logic.phases[0].state) if signal in "Gg"
            ]
            # the first phase gives green to the arterial only
            assert green and all(lane.startswith(("eb", "wb")) for lane in green)
        trace = _run(90.0, observe)
    assert set(trace.edges) == {vehicle for vehicle, *_ in vehicles}
    assert stopped_at_red, "no vehicle ever waited at a red light"
    assert {"cross1", "cross2"} <= trace.arrived
    assert {"eb0", "eb1", "eb2"} <= trace.edges["east0"]
    assert trace.collisions == 0
    assert trace.teleports == 0
