"""The one place that talks to SUMO (libsumo): start, read state as arrays, apply commands.

The rest of fleetsafe speaks snake_case numpy arrays; TraCI's camelCase API is wrapped here.
Reading uses variable subscriptions made once per vehicle at departure, so a step costs one
`getAllSubscriptionResults` call plus one list comprehension per variable.

Positions are SUMO's: the front-bumper centre of each vehicle (fleetsafe's ego reference point),
x east, y north; SUMO angles are compass degrees (0 = north, clockwise).
"""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

_VARS: tuple[int, ...] = ()


class SumoError(RuntimeError):
    """SUMO refused to start or failed during a run; the message is SUMO's."""


_PREFLIGHT_OK: set[str] = set()


def preflight(net_file: Path, route_file: Path | None, *, timeout_s: float = 120.0) -> None:
    """Load the inputs in a separate `sumo` process first (cached by content).

    libsumo runs SUMO inside this process, and SUMO can crash on malformed input instead of
    reporting it; a child process turns that into a SumoError carrying SUMO's own message.
    """
    import hashlib
    import subprocess

    h = hashlib.sha256(net_file.read_bytes())
    if route_file is not None:
        h.update(route_file.read_bytes())
    key = h.hexdigest()
    if key in _PREFLIGHT_OK:
        return
    cmd = [sumo_binary(), "-n", str(net_file), "--end", "0", "--no-step-log", "true"]
    if route_file is not None:
        cmd += ["-r", str(route_file)]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
    except subprocess.TimeoutExpired as exc:
        raise SumoError(f"SUMO did not load the inputs within {timeout_s:g} s") from exc
    if proc.returncode != 0:
        lines = [ln for ln in (proc.stderr + proc.stdout).splitlines() if ln.strip()]
        code = (
            f"SUMO crashed (signal {-proc.returncode})"
            if proc.returncode < 0
            else f"exit code {proc.returncode}"
        )
        detail = "; ".join([*lines[-5:], code])
        raise SumoError(f"SUMO did not start: {detail}")
    _PREFLIGHT_OK.add(key)


def _backend(gui: bool) -> Any:
    """libsumo (in-process, fast) or, for sumo-gui, the TraCI client with the same API."""
    if gui:
        import traci

        return traci
    import libsumo

    return libsumo


@functools.cache
def sumo_binary(gui: bool = False) -> str:
    """Path of the `sumo` (or `sumo-gui`) binary shipped with the eclipse-sumo package."""
    import sumo

    name = "sumo-gui" if gui else "sumo"
    path = Path(sumo.SUMO_HOME) / "bin" / name
    if not path.exists():
        raise SumoError(f"{name} not found in {path.parent}; reinstall the eclipse-sumo package")
    return str(path)


@dataclass
class VehicleArrays:
    """State of every vehicle in the simulation after a step, one entry per vehicle."""

    ids: list[str]
    x_m: np.ndarray
    """Front-bumper centre x [m]."""
    y_m: np.ndarray
    angle_deg: np.ndarray
    """SUMO compass angle [deg] (0 = north, 90 = east)."""
    speed_mps: np.ndarray
    accel_mps2: np.ndarray
    lane_id: list[str]
    lane_pos_m: np.ndarray
    length_m: np.ndarray
    width_m: np.ndarray

    @property
    def n(self) -> int:
        return len(self.ids)

    def heading(self) -> tuple[np.ndarray, np.ndarray]:
        """Unit heading vectors (hx, hy) from the SUMO angles."""
        a = np.radians(self.angle_deg)
        return np.sin(a), np.cos(a)


class SumoSim:
    """One libsumo simulation (libsumo holds one per process)."""

    def __init__(
        self,
        *,
        net_file: Path,
        route_file: Path | None,
        step_length_s: float,
        seed: int,
        end_s: float,
        gui: bool = False,
        extra: list[str] | None = None,
        traci: bool = False,
    ) -> None:
        preflight(net_file, route_file)
        ls = _backend(gui or traci)
        c = ls.constants
        global _VARS
        _VARS = (
            c.VAR_POSITION,
            c.VAR_ANGLE,
            c.VAR_SPEED,
            c.VAR_ACCELERATION,
            c.VAR_LANE_ID,
            c.VAR_LANEPOSITION,
        )
        cmd = [
            sumo_binary(gui),
            "-n",
            str(net_file),
            "--step-length",
            f"{step_length_s:g}",
            "--seed",
            str(seed),
            "--end",
            f"{end_s:g}",
            "--no-step-log",
            "true",
            "--no-warnings",
            "true",
            "--duration-log.disable",
            "true",
            # fleetsafe counts collisions itself; SUMO only reports them (deduplicated here).
            "--collision.action",
            "warn",
            "--collision.check-junctions",
            "true",
            "--collision.mingap-factor",
            "0",
            "--time-to-teleport",
            "-1",
        ]
        if route_file is not None:
            cmd += ["-r", str(route_file)]
        if gui:
            cmd += ["--start", "true", "--quit-on-end", "true"]
        cmd += extra or []
        os.environ.setdefault("SUMO_HOME", str(Path(sumo_binary()).parent.parent))
        try:
            ls.start(cmd)
        except Exception as exc:  # libsumo raises TraCIException / FatalTraCIError
            raise SumoError(f"SUMO did not start: {exc}") from exc
        self._ls = ls
        self.step_length_s = step_length_s
        self._lane_counts: dict[str, int] = {}
        self._sumo_pairs: set[tuple[str, str]] = set()
        self.departed: list[str] = []
        self._dims: dict[str, tuple[float, float]] = {}
        """Vehicles that entered the network in the last step."""
        self.sumo_collisions: list[dict[str, Any]] = []
        self.closed = False

    # ----------------------------------------------------------------------- stepping
    def step(self) -> None:
        """Advance one step; subscribe new vehicles; collect SUMO's own collision reports."""
        ls = self._ls
        try:
            ls.simulationStep()
        except Exception as exc:
            raise SumoError(f"SUMO failed during the run: {exc}") from exc
        self.departed = list(ls.simulation.getDepartedIDList())
        for vid in self.departed:
            ls.vehicle.subscribe(vid, _VARS)
            # Static per vehicle: read once, not subscribed every step.
            self._dims[vid] = (ls.vehicle.getLength(vid), ls.vehicle.getWidth(vid))
        for col in ls.simulation.getCollisions():
            pair = (col.collider, col.victim)
            if pair not in self._sumo_pairs and pair[::-1] not in self._sumo_pairs:
                self._sumo_pairs.add(pair)
                self.sumo_collisions.append(
                    {
                        "time_s": self.time_s,
                        "collider": col.collider,
                        "victim": col.victim,
                        "type": col.type,
                    }
                )

    @property
    def time_s(self) -> float:
        return float(self._ls.simulation.getTime())

    def min_expected(self) -> int:
        """Vehicles running plus waiting to depart (0 when the demand is exhausted)."""
        return int(self._ls.simulation.getMinExpectedNumber())

    def read(self) -> VehicleArrays:
        """State of all vehicles as arrays (one comprehension per variable)."""
        c = self._ls.constants
        res = self._ls.vehicle.getAllSubscriptionResults()
        ids = list(res.keys())
        vals = list(res.values())
        pos = np.array([v[c.VAR_POSITION] for v in vals], dtype=np.float64).reshape(-1, 2)
        dims = np.array([self._dims[vid] for vid in ids], dtype=np.float64).reshape(-1, 2)
        # SUMO reports -2^30 for values it does not have (e.g. a vehicle's first step).
        speed = np.array([v[c.VAR_SPEED] for v in vals], dtype=np.float64)
        accel = np.array([v[c.VAR_ACCELERATION] for v in vals], dtype=np.float64)
        return VehicleArrays(
            ids=ids,
            x_m=pos[:, 0].copy(),
            y_m=pos[:, 1].copy(),
            angle_deg=np.array([v[c.VAR_ANGLE] for v in vals], dtype=np.float64),
            speed_mps=np.maximum(speed, 0.0),
            accel_mps2=np.where(accel < -1e6, 0.0, accel),
            lane_id=[v[c.VAR_LANE_ID] for v in vals],
            lane_pos_m=np.array([v[c.VAR_LANEPOSITION] for v in vals], dtype=np.float64),
            length_m=dims[:, 0].copy(),
            width_m=dims[:, 1].copy(),
        )

    # ----------------------------------------------------------------------- static data
    def lane_count(self, edge_id: str) -> int:
        n = self._lane_counts.get(edge_id)
        if n is None:
            n = int(self._ls.edge.getLaneNumber(edge_id)) if not edge_id.startswith(":") else 1
            self._lane_counts[edge_id] = n
        return n

    def edge_and_lane(self, vid: str, lane_id: str) -> tuple[str, int]:
        """(edge id, lane index) of a vehicle, from its lane id `<edge>_<index>` when it has
        one, else asked from SUMO (a vehicle placed off its lanes reports an empty lane id)."""
        edge, _, index = lane_id.rpartition("_")
        if edge and index.isdigit():
            return edge, int(index)
        return str(self._ls.vehicle.getRoadID(vid)), int(self._ls.vehicle.getLaneIndex(vid))

    def lateral_offset(self, vid: str) -> float:
        """Lateral offset of a vehicle from its lane centre [m] (left positive)."""
        return float(self._ls.vehicle.getLateralLanePosition(vid))

    def lane_width(self, lane_id: str) -> float:
        return float(self._ls.lane.getWidth(lane_id))

    # ----------------------------------------------------------------------- commands
    def add_vehicle(
        self,
        vid: str,
        *,
        route_edges: list[str],
        type_id: str,
        lane: int,
        pos_m: float,
        speed_mps: float,
    ) -> None:
        """Insert a vehicle now at a given lane position and speed."""
        ls = self._ls
        route_id = "r_" + "_".join(route_edges)
        if route_id not in ls.route.getIDList():
            ls.route.add(route_id, route_edges)
        ls.vehicle.add(
            vid,
            route_id,
            typeID=type_id,
            depart="now",
            departLane=str(lane),
            departPos=f"{pos_m:.3f}",
            departSpeed=f"{speed_mps:.4f}",
        )

    def take_control(self, vid: str) -> None:
        """Lift SUMO's safety checks and lane changes: fleetsafe drives this vehicle."""
        self._ls.vehicle.setSpeedMode(vid, 0)
        self._ls.vehicle.setLaneChangeMode(vid, 0)

    def release(self, vid: str) -> None:
        """Hand a vehicle back to SUMO's models."""
        ls = self._ls
        try:
            ls.vehicle.setSpeed(vid, -1.0)
            ls.vehicle.setSpeedMode(vid, 31)
            ls.vehicle.setLaneChangeMode(vid, 1621)
        except Exception:  # the vehicle may have left the network meanwhile
            pass

    def place(
        self,
        vid: str,
        *,
        edge_id: str,
        lane_index: int,
        x_m: float,
        y_m: float,
        angle_deg: float,
        speed_mps: float,
    ) -> bool:
        """Put a controlled vehicle's front at (x, y) with its heading for the next step.

        Returns False when SUMO refuses (e.g. the position is off its route); the caller then
        releases the vehicle.
        """
        ls = self._ls
        try:
            ls.vehicle.moveToXY(vid, edge_id, int(lane_index), x_m, y_m, angle_deg, 2)
            ls.vehicle.setSpeed(vid, max(speed_mps, 0.0))
        except Exception:
            return False
        return True

    def remove(self, vid: str) -> None:
        """Take a vehicle off the road (after a collision has been recorded)."""
        try:
            self._ls.vehicle.unsubscribe(vid)
            self._ls.vehicle.remove(vid, self._ls.constants.REMOVE_VAPORIZED)
        except Exception:
            pass

    def close(self) -> None:
        if not self.closed:
            try:
                self._ls.close()
            finally:
                self.closed = True

    def __enter__(self) -> SumoSim:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
