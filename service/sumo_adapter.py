"""The one place that talks to SUMO (libsumo): start, read state as arrays, apply commands.

The rest of fleetsafe speaks snake_case numpy arrays; TraCI's camelCase API is wrapped here.
Reading calls libsumo's C++ getters in a loop over the sorted vehicle ids (`service.native_read`,
compiled on first use; where it cannot be built, the Python bindings' getters mapped over the
ids: the same values) and reads only what a step needs: speed, lane position
and lane for every vehicle, acceleration for the vehicles asked for, the geometry only when
asked; static dimensions once at departure. Measured on the reference motorway this is about
half the cost of subscribing the same variables (subscriptions also build a dict per vehicle
per step). Through TraCI (sumo-gui) every call is a socket round trip, so there every variable
is subscribed once per vehicle at departure instead.

Positions are SUMO's: the front-bumper centre of each vehicle (fleetsafe's ego reference point),
x east, y north; SUMO angles are compass degrees (0 = north, clockwise).
"""

from __future__ import annotations

import bisect
import functools
import itertools
import os
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from service import native_read
from service.native_read import NO_ACCEL, PAIRS_ACCEL, NativeReader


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


class LeaderPairs(NamedTuple):
    """Same-lane pairs of a step (one entry per pair, in follower row order): each follower
    with a leader ahead on its lane, as `service.traffic.TrafficRun._monitor` takes them."""

    follower: np.ndarray
    """Row of the follower (int64)."""
    leader: np.ndarray
    """Row of its leader: the next vehicle ahead on its lane (`VehicleArrays.lane_order`)."""
    gap_m: np.ndarray
    """Leader's lane position - its length - the follower's lane position [m]."""
    speed_mps: np.ndarray
    leader_speed_mps: np.ndarray
    accel_mps2: np.ndarray
    leader_accel_mps2: np.ndarray


class VehicleArrays:
    """State of every vehicle in the simulation after a step, one entry per vehicle (ids sorted).

    Ids, speeds, lane positions, lanes and the static dimensions are read with the step;
    accelerations and the geometry (x, y, angle) on first use, for the rows asked for (most
    steps need accelerations only for monitored vehicles and their leaders, and geometry only
    while a hazard event is active). Lazy values are read in the same step: `SumoSim` loads
    everything still missing before it removes a vehicle, and once it steps on, reading a value
    not loaded yet raises RuntimeError instead of returning the next step's.
    """

    def __init__(
        self,
        *,
        ids: list[str],
        slot: np.ndarray,
        speed_mps: np.ndarray,
        lane_pos_m: np.ndarray,
        lane_code: np.ndarray,
        lane_order: tuple[np.ndarray, np.ndarray] | None = None,
        lane_names: np.ndarray,
        lane_internal: np.ndarray,
        length_m: np.ndarray,
        width_m: np.ndarray,
        reader: _StepReader | None = None,
        accel_mps2: np.ndarray | None = None,
        accel_partial: bool = False,
        xy_m: np.ndarray | None = None,
        angle_deg: np.ndarray | None = None,
        leader_pairs: LeaderPairs | None = None,
    ) -> None:
        self.ids = ids
        self.slot = slot
        """Each vehicle's `SumoSim.slot` (for callers' static per-vehicle arrays)."""
        self.speed_mps = speed_mps
        """Speed [m/s] (>= 0)."""
        self.lane_pos_m = lane_pos_m
        """Position of the front bumper along the lane [m]."""
        self.lane_code = lane_code
        """Lane of each vehicle as an index into ``lane_names`` (same code, same lane)."""
        self.lane_order = lane_order
        """The rows sorted by (``lane_code``, ``lane_pos_m``) and each row's same-lane leader
        (the next row of its lane in that order, -1: none), where SUMO's lane lists gave that
        order (checked: each row once, positions strictly increasing along each lane); None:
        not known (sort them)."""
        self.leader_pairs = leader_pairs
        """The same-lane pairs of the vehicles `SumoSim.read` was asked for (None: not read)."""
        self._lane_names = lane_names
        self._lane_internal = lane_internal
        self.length_m = length_m
        self.width_m = width_m
        self._reader = reader
        n = len(ids)
        self._accel = np.zeros(n) if accel_mps2 is None else accel_mps2
        self._accel_known: np.ndarray | None = None
        """Which rows' accelerations are read (None: all of them)."""
        if accel_mps2 is None:
            self._accel_known = np.zeros(n, dtype=np.bool_)
        elif accel_partial:  # NaN where the C++ reader did not read one
            self._accel_known = accel_mps2 == accel_mps2
        self._xy = xy_m
        self._angle = angle_deg
        self._heading: tuple[np.ndarray, np.ndarray] | None = None

    @property
    def n(self) -> int:
        return len(self.ids)

    # ------------------------------------------------------------------ lanes
    def lane_ids_at(self, rows: np.ndarray) -> list[str]:
        """SUMO lane id of the vehicles in ``rows`` (``""`` when one is on no lane)."""
        out: list[str] = self._lane_names[self.lane_code[rows]].tolist()
        return out

    def lane_of(self, i: int) -> str:
        """SUMO lane id of the vehicle in row ``i``."""
        return str(self._lane_names[self.lane_code[i]])

    def on_no_lane_at(self, rows: np.ndarray | slice) -> np.ndarray:
        """Whether the vehicles in ``rows`` are on no lane (SUMO took them off the network:
        see `service.traffic.TrafficRun._drop_missing`)."""
        return np.asarray(self._lane_names[self.lane_code[rows]] == "", dtype=np.bool_)

    @property
    def internal(self) -> np.ndarray:
        """Whether each vehicle is on a junction-internal lane (id starting with ':')."""
        return np.asarray(self._lane_internal[self.lane_code], dtype=np.bool_)

    # ------------------------------------------------------------------ acceleration
    def accel_at(self, rows: np.ndarray) -> np.ndarray:
        """Acceleration [m/s^2] of the vehicles in ``rows`` (0 where SUMO has none yet)."""
        rows = np.asarray(rows, dtype=np.int64)
        known = self._accel_known  # None: all of them
        if known is not None:
            missing = rows[~known[rows]]
            if missing.size:
                if missing.size > 1:
                    missing = np.unique(missing)  # sorted, each row once
                self._accel[missing] = self._reader_now().accel(missing)
                known[missing] = True
        return self._accel[rows]

    def accel_read(self) -> np.ndarray:
        """Whether each row's acceleration is read already (with the step, or by `accel_at`)."""
        known = self._accel_known
        return np.ones(self.n, dtype=np.bool_) if known is None else known.copy()

    @property
    def accel_mps2(self) -> np.ndarray:
        """Acceleration [m/s^2] of every vehicle (0 where SUMO has none yet)."""
        known = self._accel_known
        if known is not None and not known.all():
            self.accel_at(np.flatnonzero(~known))
        return self._accel

    # ------------------------------------------------------------------ geometry
    def _reader_now(self) -> _StepReader:
        if self._reader is None:
            raise RuntimeError("these vehicle arrays are from an earlier step; read them again")
        return self._reader

    def _geometry(self) -> tuple[np.ndarray, np.ndarray]:
        if self._xy is None or self._angle is None:
            self._xy, self._angle = self._reader_now().geometry(None)
        return self._xy, self._angle

    @property
    def geometry_loaded(self) -> bool:
        return self._xy is not None

    @property
    def x_m(self) -> np.ndarray:
        """Front-bumper centre x [m]."""
        return self._geometry()[0][:, 0]

    @property
    def y_m(self) -> np.ndarray:
        """Front-bumper centre y [m]."""
        return self._geometry()[0][:, 1]

    @property
    def angle_deg(self) -> np.ndarray:
        """SUMO compass angle [deg] (0 = north, 90 = east)."""
        return self._geometry()[1]

    def xy_at(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Front-bumper centres (x, y) [m] of the vehicles in ``rows`` only (all of them when
        the geometry is loaded already)."""
        rows = np.asarray(rows, dtype=np.int64)
        if self._xy is None:
            xy, _ = self._reader_now().geometry(rows, angles=False)
            return xy[:, 0], xy[:, 1]
        return self._xy[rows, 0], self._xy[rows, 1]

    def load_all(self) -> None:
        """Read every lazy value now (before the simulation changes)."""
        if self.n:
            self.accel_mps2  # noqa: B018
            self._geometry()

    def heading(self) -> tuple[np.ndarray, np.ndarray]:
        """Unit heading vectors (hx, hy) from the SUMO angles (computed once a step)."""
        if self._heading is None:
            a = np.radians(self.angle_deg)
            self._heading = (np.sin(a), np.cos(a))
        return self._heading


def lane_id_parts(lane_id: str) -> tuple[str, int] | None:
    """(edge id, lane index) a SUMO lane id `<edge>_<index>` names (junction lanes too), None
    where it names none (a vehicle off its lanes reports ``""``)."""
    edge, _, index = lane_id.rpartition("_")
    return (edge, int(index)) if edge and index.isdigit() else None


def sumo_accel(raw: np.ndarray) -> np.ndarray:
    """Accelerations [m/s^2] as SUMO reports them, 0 where it has none (it reports -2^30 for
    values it does not have, e.g. a vehicle's first step)."""
    return np.where(raw < -1e6, 0.0, raw)


class _LazyReader:
    """Per-vehicle libsumo getters over lists of ids, into arrays (C-level map, no Python
    frame per vehicle: the SWIG functions are called directly)."""

    def __init__(self, ls: Any) -> None:
        raw = getattr(ls, "_libsumo", None)

        def getter(domain: str, name: str) -> Any:
            fn = getattr(raw, f"{domain}_{name}", None) if raw is not None else None
            return fn if fn is not None else getattr(getattr(ls, domain), name)

        self.speed = getter("vehicle", "getSpeed")
        self.lane_position = getter("vehicle", "getLanePosition")
        self.lane_id = getter("vehicle", "getLaneID")
        self.acceleration = getter("vehicle", "getAcceleration")
        self.position = getter("vehicle", "getPosition")
        self.angle = getter("vehicle", "getAngle")
        self.lane_vehicles = getter("lane", "getLastStepVehicleIDs")

    def floats(self, fn: Any, ids: list[str]) -> np.ndarray:
        return np.fromiter(map(fn, ids), dtype=np.float64, count=len(ids))

    def accel(self, ids: list[str]) -> np.ndarray:
        return sumo_accel(self.floats(self.acceleration, ids))

    def geometry(self, ids: list[str], *, angles: bool = True) -> tuple[np.ndarray, np.ndarray]:
        n = len(ids)
        flat = itertools.chain.from_iterable(map(self.position, ids))
        xy = np.fromiter(flat, dtype=np.float64, count=2 * n).reshape(n, 2)
        ang = self.floats(self.angle, ids) if angles else np.zeros(0)
        return xy, ang


class _StepReader:
    """Lazy reads of one step's vehicles by row: in C++ (`service.native_read`) while the
    native reader holds this step's ids, else through the Python getters (same values)."""

    def __init__(
        self, get: _LazyReader, ids: list[str], native: NativeReader | None, version: int
    ) -> None:
        self._get = get
        self._ids = ids
        self._native = native
        self._version = version

    def _native_now(self) -> NativeReader | None:
        nat = self._native
        return nat if nat is not None and nat.version == self._version else None

    def accel(self, rows: np.ndarray) -> np.ndarray:
        """Accelerations [m/s^2] of ``rows`` (0 where SUMO has none yet)."""
        nat = self._native_now()
        a = nat.accel(rows) if nat is not None else None
        if a is None:
            return self._get.accel([self._ids[i] for i in rows.tolist()])
        return sumo_accel(a)

    def geometry(
        self, rows: np.ndarray | None, *, angles: bool = True
    ) -> tuple[np.ndarray, np.ndarray]:
        """(x, y) [m] as an (m, 2) array and compass angles [deg] of ``rows`` (all: None)."""
        nat = self._native_now()
        got = nat.geometry(rows, angles=angles) if nat is not None else None
        if got is not None:
            return got
        ids = self._ids if rows is None else [self._ids[i] for i in rows.tolist()]
        return self._get.geometry(ids, angles=angles)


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
        # Through TraCI (a socket per call) state is read by variable subscriptions; libsumo
        # calls are cheap enough to read each variable only for the vehicles that need it.
        self._subscribed = bool(gui or traci)
        self._vars = (
            c.VAR_SPEED,
            c.VAR_LANEPOSITION,
            c.VAR_LANE_ID,
            c.VAR_ACCELERATION,
            c.VAR_POSITION,
            c.VAR_ANGLE,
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
        self._get = _LazyReader(ls)
        lib = native_read.load() if not self._subscribed else None
        self._native = NativeReader(lib) if lib is not None else None
        """C++ bulk reads (`service.native_read`); None: the Python getters."""
        self._ids_version = 0
        """Counts changes of `_alive` (the native reader is given the ids again after one)."""
        self._step_ids: list[str] = []
        self._step_slots = np.zeros(0, dtype=np.int64)
        self._step_dims = (np.zeros(0), np.zeros(0))
        self._step_ids_version = -1
        """`_alive`, its slots and their (length, width) [m] as of `_step_ids_version` (what
        `read` hands out)."""
        self.step_length_s = step_length_s
        self.read_accel = NO_ACCEL
        """Which accelerations the C++ reader reads with the step, where available: none (on
        first use by row), every vehicle's (`native_read.ALL_ACCEL`: cheaper when most
        vehicles are monitored) or the monitored pairs' members only
        (`native_read.PAIRS_ACCEL`, with ``pair_flags``; the rest on first use). The same
        values either way."""
        self._lane_counts: dict[str, int] = {}
        self._lane_facts: dict[str, tuple[str, int, int]] = {}
        self._sumo_pairs: set[tuple[str, str]] = set()
        self.departed: list[str] = []
        """Vehicles that entered the network in the last step."""
        # Static per vehicle, read once at departure: a slot per vehicle into these arrays.
        self._slot: dict[str, int] = {}
        self._length_m = np.zeros(1024)
        self._width_m = np.zeros(1024)
        # Lane table: a code per lane id (the last entry, "", is "on no lane").
        names = [str(x) for x in ls.lane.getIDList()] if not self._subscribed else []
        self._lane_names: list[str] = [*names, ""]
        self._listed = len(names)
        """Lanes whose vehicle lists `_lane_codes` may read (the table's first entries)."""
        self._empty = len(names)
        """Code of "on no lane"."""
        self._lane_code: dict[str, int] = {n: i for i, n in enumerate(self._lane_names)}
        self._lane_names_arr = np.array(self._lane_names, dtype=object)
        self._lane_internal = np.array([n.startswith(":") for n in self._lane_names])
        self._lane_length_m: dict[str, float] = {}
        """Length [m] of each lane asked for (`route_rest_m`)."""
        if self._native is not None:
            self._native.set_lanes(names)
        self._last: VehicleArrays | None = None
        self._alive: list[str] = []
        self._alive_slots: list[int] = []
        """The slot of each vehicle of `_alive`, in the same order."""
        """Vehicles departed and neither arrived nor removed, sorted (what subscriptions would
        report: a vehicle SUMO has taken off its lanes, e.g. after a failed moveToXY, is still
        there with SUMO's invalid values, unlike in getIDList)."""
        self.sumo_collisions: list[dict[str, Any]] = []
        self.closed = False

    # ----------------------------------------------------------------------- stepping
    def step(self) -> None:
        """Advance one step; note new vehicles; collect SUMO's own collision reports."""
        ls = self._ls
        self._expire()
        try:
            ls.simulationStep()
        except Exception as exc:
            raise SumoError(f"SUMO failed during the run: {exc}") from exc
        self.departed = list(ls.simulation.getDepartedIDList())
        if self.departed:
            self._register(self.departed)
        if not self._subscribed:
            for vid in ls.simulation.getArrivedIDList():
                self._forget(vid)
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

    def _register(self, vids: list[str]) -> None:
        """Slots and static dimensions of newly departed vehicles (read once, not per step)."""
        ls = self._ls
        need = len(self._slot) + len(vids)
        if need > self._length_m.size:
            size = max(need, 2 * self._length_m.size)
            self._length_m = np.resize(self._length_m, size)
            self._width_m = np.resize(self._width_m, size)
        for vid in vids:
            slot = self._slot.get(vid)
            if slot is None:
                slot = self._slot[vid] = len(self._slot)
            if self._subscribed:
                ls.vehicle.subscribe(vid, self._vars)
            else:
                i = bisect.bisect_left(self._alive, vid)
                if i == len(self._alive) or self._alive[i] != vid:
                    self._alive.insert(i, vid)
                    self._alive_slots.insert(i, slot)
                    self._ids_version += 1
            self._length_m[slot] = ls.vehicle.getLength(vid)
            self._width_m[slot] = ls.vehicle.getWidth(vid)

    def _forget(self, vid: str) -> None:
        i = bisect.bisect_left(self._alive, vid)
        if i < len(self._alive) and self._alive[i] == vid:
            del self._alive[i]
            del self._alive_slots[i]
            self._ids_version += 1

    def _expire(self) -> None:
        """The last arrays' lazy values can no longer be read once the simulation moves on."""
        if self._last is not None:
            self._last._reader = None
            self._last = None

    def slot(self, vid: str) -> int:
        """A vehicle's slot: a small integer, fixed from its departure on (index for static
        per-vehicle arrays kept by callers)."""
        return self._slot[vid]

    @property
    def time_s(self) -> float:
        return float(self._ls.simulation.getTime())

    def min_expected(self) -> int:
        """Vehicles running plus waiting to depart (0 when the demand is exhausted)."""
        return int(self._ls.simulation.getMinExpectedNumber())

    def read(self, pair_flags: np.ndarray | None = None) -> VehicleArrays:
        """State of all vehicles as arrays (ids sorted); see `VehicleArrays` for what is lazy.

        ``pair_flags`` (bool by `slot`): also the same-lane pairs of the flagged vehicles
        (`VehicleArrays.leader_pairs`), where the C++ reader read the lanes' order and the
        accelerations (`read_accel`: all, or the pairs') this step."""
        if self._subscribed:
            arr = self._read_subscribed()
        else:
            g = self._get
            if self._step_ids_version != self._ids_version:
                # A new id list only when vehicles came or went (arrays of a step are read-only
                # to their users, so unchanged steps share them).
                self._step_ids = list(self._alive)
                self._step_slots = slots = np.array(self._alive_slots, dtype=np.int64)
                self._step_dims = self._length_m[slots], self._width_m[slots]
                self._step_ids_version = self._ids_version
            ids, slots = self._step_ids, self._step_slots
            nat = self._native
            n = len(ids)
            lists = 2 * self._listed < n  # lane codes from the lanes' vehicle lists
            got = None
            pairs = None
            if nat is not None:
                if nat.version != self._ids_version:
                    nat.set_ids(ids, self._ids_version)
                if pair_flags is not None and not nat.has_rows:
                    nat.set_rows(slots, self._step_dims[0])
                got = nat.read(
                    accel=self.read_accel, lanes=self._empty if lists else None, flags=pair_flags
                )
            accel = order = None
            if got is None:
                speed = np.maximum(g.floats(g.speed, ids), 0.0)
                pos = g.floats(g.lane_position, ids)
                code = self._lane_codes(ids, None)
            else:
                speed, pos = got.speed, got.pos  # negative speeds already 0, as above
                accel = got.accel  # SUMO's "none" already 0 (as `sumo_accel` makes it)
                order = got.sorted
                code = got.code if order is not None else self._lane_codes(ids, got.code)
                if got.pairs is not None:
                    pairs = LeaderPairs(*got.pairs)
            arr = VehicleArrays(
                ids=ids,
                slot=slots,
                speed_mps=speed,
                lane_pos_m=pos,
                lane_code=code,
                lane_order=order,
                lane_names=self._lane_names_arr,
                lane_internal=self._lane_internal,
                length_m=self._step_dims[0],
                width_m=self._step_dims[1],
                reader=_StepReader(g, ids, nat, self._ids_version),
                accel_mps2=accel,
                accel_partial=accel is not None and self.read_accel == PAIRS_ACCEL,
                leader_pairs=pairs,
            )
        self._last = arr
        return arr

    def _lane_codes(self, ids: list[str], listed: np.ndarray | None) -> np.ndarray:
        """Lane code of every vehicle: from the lanes' vehicle lists when there are fewer lanes
        than vehicles, else from each vehicle's lane id (both give the same codes). ``listed``:
        the codes the C++ reader took from the lists (rows on none of them at "on no lane")."""
        g, n = self._get, len(ids)
        empty = self._empty
        if 2 * self._listed < n:
            if listed is not None:
                code = listed
            else:
                code = np.full(n, empty, dtype=np.int64)
                row = dict(zip(ids, range(n), strict=True))
                for k in range(self._listed):
                    on = g.lane_vehicles(self._lane_names[k])
                    if on:
                        code[np.fromiter(map(row.__getitem__, on), np.int64, count=len(on))] = k
            off = np.flatnonzero(code == empty)
            if off.size:  # on no lane, or on a lane the table does not know yet
                code[off] = list(map(self._code, map(g.lane_id, [ids[i] for i in off])))
            return code
        return np.fromiter(map(self._code, map(g.lane_id, ids)), dtype=np.int64, count=n)

    def _code(self, lane_id: str) -> int:
        c = self._lane_code.get(lane_id)
        if c is None:
            c = self._lane_code[lane_id] = len(self._lane_names)
            self._lane_names.append(lane_id)
            self._lane_names_arr = np.array(self._lane_names, dtype=object)
            self._lane_internal = np.array([n.startswith(":") for n in self._lane_names])
        return c

    def _read_subscribed(self) -> VehicleArrays:
        c = self._ls.constants
        res = self._ls.vehicle.getAllSubscriptionResults()
        ids = sorted(res)  # sorted, as every reader's rows are (the results come by departure)
        vals = [res[vid] for vid in ids]
        n = len(ids)
        slots = np.fromiter(map(self._slot.__getitem__, ids), dtype=np.int64, count=n)
        pos = np.array([v[c.VAR_POSITION] for v in vals], dtype=np.float64).reshape(-1, 2)
        speed = np.array([v[c.VAR_SPEED] for v in vals], dtype=np.float64)
        accel = np.array([v[c.VAR_ACCELERATION] for v in vals], dtype=np.float64)
        lane = np.fromiter((self._code(v[c.VAR_LANE_ID]) for v in vals), np.int64, count=n)
        return VehicleArrays(
            ids=ids,
            slot=slots,
            speed_mps=np.maximum(speed, 0.0),
            lane_pos_m=np.array([v[c.VAR_LANEPOSITION] for v in vals], dtype=np.float64),
            lane_code=lane,
            lane_names=self._lane_names_arr,
            lane_internal=self._lane_internal,
            length_m=self._length_m[slots],
            width_m=self._width_m[slots],
            accel_mps2=sumo_accel(accel),
            xy_m=pos,
            angle_deg=np.array([v[c.VAR_ANGLE] for v in vals], dtype=np.float64),
        )

    # ----------------------------------------------------------------------- static data
    def lane_count(self, edge_id: str) -> int:
        n = self._lane_counts.get(edge_id)
        if n is None:
            n = int(self._ls.edge.getLaneNumber(edge_id)) if not edge_id.startswith(":") else 1
            self._lane_counts[edge_id] = n
        return n

    def lane_facts(self, vid: str, lane_id: str) -> tuple[str, int, int]:
        """(edge id, lane index, the edge's lane count) of a vehicle, as `edge_and_lane` and
        `lane_count` give them; kept by lane id where the id names them (static: the network's
        lanes do not change during a simulation)."""
        facts = self._lane_facts.get(lane_id)
        if facts is None:
            edge, lane = self.edge_and_lane(vid, lane_id)
            facts = (edge, lane, self.lane_count(edge))
            if lane_id_parts(lane_id) is not None:  # from the id alone, not asked from SUMO
                self._lane_facts[lane_id] = facts
        return facts

    def edge_and_lane(self, vid: str, lane_id: str) -> tuple[str, int]:
        """(edge id, lane index) of a vehicle, from its lane id `<edge>_<index>` when it has
        one, else asked from SUMO (a vehicle placed off its lanes reports an empty lane id)."""
        parts = lane_id_parts(lane_id)
        if parts is not None:
            return parts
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

    def route_rest_m(self, arr: VehicleArrays, rows: np.ndarray, enough_m: float) -> np.ndarray:
        """Distance [m] from the front of each vehicle in ``rows`` to the end of its route
        (where it leaves the network), exact below ``enough_m``; at or above it, a lower bound
        that is (the rest of its lane). Asks SUMO only for the vehicles whose lane ends closer
        than ``enough_m`` (their driving distance to the route's end); 0 for one on no lane
        or whose route's end SUMO cannot reach."""
        ls = self._ls
        lanes = arr.lane_ids_at(rows)
        lane_len = np.fromiter(map(self._lane_length, lanes), np.float64, count=len(lanes))
        rest = lane_len - arr.lane_pos_m[rows]
        for k in np.flatnonzero(rest < enough_m).tolist():
            if not lanes[k]:
                rest[k] = 0.0
                continue
            vid = arr.ids[int(rows[k])]
            # The route as it is now (a placement by moveToXY may have replaced it); its last
            # edge's lanes are taken to be as long as its first (as netconvert builds them).
            last = str(ls.vehicle.getRoute(vid)[-1])
            d = float(ls.vehicle.getDrivingDistance(vid, last, self._lane_length(f"{last}_0")))
            rest[k] = d if d > -1e6 else 0.0  # SUMO's -2^30: not on its route ahead
        return rest

    def _lane_length(self, lane: str) -> float:
        """Length [m] of a lane (0 for "on no lane"), asked of SUMO once."""
        got = self._lane_length_m.get(lane)
        if got is None:
            got = self._lane_length_m[lane] = float(self._ls.lane.getLength(lane)) if lane else 0.0
        return got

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
        if self._last is not None:
            self._last.load_all()  # what this step's arrays have not read yet, while it is there
        try:
            self._forget(vid)
            if self._subscribed:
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
