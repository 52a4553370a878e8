"""The deployment of docker/compose.yaml as local processes (no Docker engine needed).

`python -m service.topology up [--dir DIR] [--http-port P] [--zenoh-port P]
[--scheduler-port P] [--workers N] [--api-key KEY]` starts, in this order, what the compose
file describes:

- ``zenohd``: a Zenoh router. zenohd is a separate binary; here it is a Python Zenoh session
  in router mode (`python -m service.topology router --listen ENDPOINT`, the same router
  `service.telemetry.Hub` opens), listening on the endpoint of the compose command;
- ``scheduler``: `python -m dask scheduler` with the compose command's arguments;
- ``worker`` x N (compose: ``deploy.replicas``): `python -m dask worker` likewise;
- ``service``: `fleetsafe serve` (`python -m service.cli serve`).

Every process gets the ``environment`` of its compose service, and every command its compose
``command``, with the compose host names and ports (``zenohd:7447``, ``scheduler:8786``,
``0.0.0.0``) rewritten to loopback and the chosen ports, and the ``/data`` volume to a folder
under ``--dir``. So the settings a test exercises here are those the containers get. It prints
the service URL, the Zenoh endpoint and the Dask address, and runs until Ctrl-C or SIGTERM,
which stops the processes in reverse order. Logs: ``DIR/logs/<name>.log``.

`Topology` is the same as a context manager (tests/integration/test_deployment.py).
"""

from __future__ import annotations

import argparse
import os
import re
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
COMPOSE_FILE = ROOT / "docker" / "compose.yaml"
START_TIMEOUT_S = 60.0
"""Longest wait for one process to come up [s]."""
STOP_TIMEOUT_S = 15.0
"""Longest wait for one process to stop after SIGTERM before SIGKILL [s]."""
ORDER = ("zenohd", "scheduler", "worker", "service")
"""Start order (the compose ``depends_on`` order); stopped in reverse."""

_SUBST = re.compile(r"\$\{(?P<name>[A-Za-z_][A-Za-z0-9_]*)(?:(?P<op>:?[-?])(?P<arg>[^}]*))?\}")


class TopologyError(RuntimeError):
    """The compose file does not describe the expected topology, or a process did not start."""


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port free on ``host`` right now."""
    with socket.socket() as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def load_compose(path: Path = COMPOSE_FILE) -> dict[str, Any]:
    """The compose file as data (YAML, anchors and merge keys resolved)."""
    import yaml

    try:
        data = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise TopologyError(f"{path}: cannot read the compose file: {exc.strerror}") from None
    except yaml.YAMLError as exc:
        raise TopologyError(f"{path}: not valid YAML: {exc}") from None
    if not isinstance(data, dict) or not isinstance(data.get("services"), dict):
        raise TopologyError(f"{path}: no 'services' mapping")
    missing = [s for s in ORDER if s not in data["services"]]
    if missing:
        raise TopologyError(f"{path}: services {missing} are missing (expected {list(ORDER)})")
    return data


def interpolate(value: str, variables: Mapping[str, str]) -> str:
    """Compose variable interpolation: ``${X}``, ``${X:-default}``, ``${X-default}``,
    ``${X:?error}``, ``${X?error}`` from ``variables``; ``$$`` is a literal ``$``."""

    def sub(m: re.Match[str]) -> str:
        name, op, arg = m.group("name"), m.group("op"), m.group("arg") or ""
        present = name in variables
        val = variables.get(name, "")
        empty = not present or (op is not None and op.startswith(":") and val == "")
        if op in ("-", ":-"):
            return arg if empty else val
        if op in ("?", ":?"):
            if empty:
                raise TopologyError(f"${{{name}}} must be set: {arg}")
            return val
        return val

    parts = value.split("$$")
    return "$".join(_SUBST.sub(sub, p) for p in parts)


def service_environment(compose: Mapping[str, Any], name: str) -> dict[str, str]:
    """The ``environment`` of a compose service as a mapping (list or mapping form)."""
    env = compose["services"][name].get("environment") or {}
    if isinstance(env, list):
        out = {}
        for item in env:
            k, _, v = str(item).partition("=")
            out[k] = v
        return out
    return {str(k): "" if v is None else str(v) for k, v in env.items()}


def service_command(compose: Mapping[str, Any], name: str) -> list[str]:
    """The ``command`` of a compose service as a list of arguments."""
    cmd = compose["services"][name].get("command")
    if isinstance(cmd, str):
        import shlex

        return shlex.split(cmd)
    if not isinstance(cmd, list) or not cmd:
        raise TopologyError(f"compose service {name!r} has no command")
    return [str(c) for c in cmd]


def _option(args: Sequence[str], name: str) -> str | None:
    for i, a in enumerate(args):
        if a == name and i + 1 < len(args):
            return args[i + 1]
        if a.startswith(name + "="):
            return a.split("=", 1)[1]
    return None


@dataclass(frozen=True)
class ComposePorts:
    """The ports the compose file's processes listen on inside their containers."""

    zenoh: int
    scheduler: int
    http: int

    @classmethod
    def of(cls, compose: Mapping[str, Any]) -> ComposePorts:
        z = _option(service_command(compose, "zenohd"), "--listen") or ""
        m = re.fullmatch(r"tcp/[^:]+:(\d+)", z)
        if m is None:
            raise TopologyError(f"zenohd --listen {z!r} is not tcp/HOST:PORT")
        sched = _option(service_command(compose, "scheduler"), "--port")
        http = _option(service_command(compose, "service"), "--port")
        if sched is None or http is None:
            raise TopologyError("the scheduler and service commands must name their --port")
        return cls(zenoh=int(m.group(1)), scheduler=int(sched), http=int(http))


@dataclass
class Topology:
    """The compose topology as local processes; `start` / `stop` or a ``with`` block."""

    workdir: Path
    http_port: int = 0
    zenoh_port: int = 0
    scheduler_port: int = 0
    workers: int | None = None
    """Dask worker processes (None: the compose file's ``deploy.replicas``)."""
    api_key: str | None = None
    """FLEETSAFE_API_KEYS for the service (None: the compose default)."""
    variables: Mapping[str, str] = field(default_factory=dict)
    """Compose interpolation variables (``${...}``); the environment is not read."""
    extra_env: Mapping[str, str] = field(default_factory=dict)
    """Added to every process's environment (e.g. FLEETSAFE_FAULT_* test hooks)."""
    compose_file: Path = COMPOSE_FILE
    host: str = "127.0.0.1"

    def __post_init__(self) -> None:
        self.workdir = Path(self.workdir)
        self.compose = load_compose(self.compose_file)
        self.inside = ComposePorts.of(self.compose)
        self.http_port = self.http_port or free_port(self.host)
        self.zenoh_port = self.zenoh_port or free_port(self.host)
        self.scheduler_port = self.scheduler_port or free_port(self.host)
        replicas = (self.compose["services"]["worker"].get("deploy") or {}).get("replicas", 1)
        self.n_workers = int(replicas) if self.workers is None else self.workers
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        self.logs = self.workdir / "logs"

    # ------------------------------------------------------------------ addresses
    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.http_port}"

    @property
    def zenoh_endpoint(self) -> str:
        return f"tcp/{self.host}:{self.zenoh_port}"

    @property
    def dask_address(self) -> str:
        return f"tcp://{self.host}:{self.scheduler_port}"

    @property
    def data_dir(self) -> Path:
        return self.workdir / "data"

    def _rewrite(self, text: str) -> str:
        """Compose host names, ports and volumes -> this machine's."""
        i = self.inside
        text = re.sub(rf"\bzenohd:{i.zenoh}\b", f"{self.host}:{self.zenoh_port}", text)
        text = re.sub(rf"\bscheduler:{i.scheduler}\b", f"{self.host}:{self.scheduler_port}", text)
        text = re.sub(rf"\bservice:{i.http}\b", f"{self.host}:{self.http_port}", text)
        text = text.replace("0.0.0.0", self.host)
        if text == "/data" or text.startswith("/data/"):
            text = str(self.data_dir) + text[len("/data") :]
        return text

    def environment(self, name: str) -> dict[str, str]:
        """The environment a process of compose service ``name`` gets here."""
        variables = dict(self.variables)
        if self.api_key is not None:
            variables["FLEETSAFE_API_KEYS"] = self.api_key
        env = {
            k: self._rewrite(interpolate(v, variables))
            for k, v in service_environment(self.compose, name).items()
        }
        base = {k: v for k, v in os.environ.items() if not k.startswith("FLEETSAFE_")}
        base["PYTHONPATH"] = str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")
        return {**base, **env, **self.extra_env}

    def command(self, name: str, index: int = 0) -> list[str]:
        """The command a process of compose service ``name`` runs here."""
        args = [self._rewrite(a) for a in service_command(self.compose, name)]
        if name == "zenohd":  # zenohd --listen tcp/0.0.0.0:7447 -> a Python router session
            return [sys.executable, "-m", "service.topology", "router",
                    "--listen", self.zenoh_endpoint]  # fmt: skip
        if name == "scheduler":
            args = _replace_option(args, "--port", str(self.scheduler_port))
        if name == "service":
            args = _replace_option(args, "--port", str(self.http_port))
        if args[0] == "dask":
            cmd = [sys.executable, "-m", "dask", *args[1:]]
            if name == "worker":
                cmd += ["--name", f"worker-{index + 1}"]
            return cmd
        if args[0] == "fleetsafe":
            return [sys.executable, "-m", "service.cli", *args[1:]]
        raise TopologyError(f"compose service {name!r}: unknown program {args[0]!r}")

    # ------------------------------------------------------------------ lifecycle
    def _spawn(self, proc_name: str, service: str, index: int = 0) -> subprocess.Popen[bytes]:
        self.logs.mkdir(parents=True, exist_ok=True)
        with open(self.logs / f"{proc_name}.log", "ab") as log:
            proc = subprocess.Popen(
                self.command(service, index),
                cwd=ROOT,
                env=self.environment(service),
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=subprocess.STDOUT,
            )
        self.procs[proc_name] = proc
        return proc

    def _wait(self, what: str, ready: Any, proc: subprocess.Popen[bytes]) -> None:
        deadline = time.monotonic() + START_TIMEOUT_S
        while not ready():
            if proc.poll() is not None:
                raise TopologyError(f"{what} exited with code {proc.returncode}; see {self.logs}")
            if time.monotonic() > deadline:
                raise TopologyError(f"{what} did not come up in {START_TIMEOUT_S:g} s")
            time.sleep(0.2)

    def start_router(self) -> None:
        """Start (or restart) the Zenoh router and wait until it accepts connections."""
        proc = self._spawn("zenohd", "zenohd")
        self._wait("the Zenoh router", lambda: _accepts(self.host, self.zenoh_port), proc)

    def kill(self, proc_name: str) -> None:
        """``kill -9`` one process of the topology (a fault) and reap it."""
        proc = self.procs.pop(proc_name)
        proc.kill()
        proc.wait(STOP_TIMEOUT_S)

    def start(self) -> Topology:
        self.data_dir.mkdir(parents=True, exist_ok=True)
        try:
            self.start_router()
            sched = self._spawn("scheduler", "scheduler")
            self._wait(
                "the Dask scheduler", lambda: _accepts(self.host, self.scheduler_port), sched
            )
            for i in range(self.n_workers):
                self._spawn(f"worker-{i + 1}", "worker", i)
            self._wait("the Dask workers", lambda: self.dask_workers() >= self.n_workers, sched)
            svc = self._spawn("service", "service")
            self._wait("the service", self._healthy, svc)
        except BaseException:
            self.stop()
            raise
        return self

    def dask_workers(self) -> int:
        """Workers the scheduler knows now (0 if it cannot be asked)."""
        from distributed import Client

        try:
            with Client(self.dask_address, timeout=5) as c:
                return len(c.scheduler_info(n_workers=-1)["workers"])
        except Exception:
            return 0

    def _healthy(self) -> bool:
        import httpx

        try:
            return httpx.get(self.url + "/health", timeout=2).status_code == 200
        except httpx.HTTPError:
            return False

    def stop(self) -> None:
        """SIGTERM every process in reverse start order (SIGKILL after STOP_TIMEOUT_S)."""
        for name in reversed(list(self.procs)):
            proc = self.procs.pop(name)
            if proc.poll() is None:
                proc.terminate()
                try:
                    proc.wait(STOP_TIMEOUT_S)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait(STOP_TIMEOUT_S)

    def __enter__(self) -> Topology:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()


def _replace_option(args: list[str], name: str, value: str) -> list[str]:
    out = list(args)
    for i, a in enumerate(out):
        if a == name and i + 1 < len(out):
            out[i + 1] = value
            return out
    return [*out, name, value]


def _accepts(host: str, port: int) -> bool:
    try:
        with socket.create_connection((host, port), timeout=1):
            return True
    except OSError:
        return False


# --------------------------------------------------------------------------- commands
def _stop_on_sigterm() -> None:
    def handler(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, handler)


def run_router(listen: str) -> int:
    """A Zenoh router session listening on ``listen`` until SIGTERM or Ctrl-C."""
    from service.telemetry import Hub, TelemetrySettings

    hub = Hub(TelemetrySettings(zenoh_listen=listen, zenoh_connect=listen))
    if hub.mode != "router":
        hub.close()
        print(f"fleetsafe router: error: cannot listen on {listen}", file=sys.stderr)
        return 1
    print(f"fleetsafe router: listening on {listen}", file=sys.stderr, flush=True)
    _stop_on_sigterm()
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        pass
    finally:
        hub.close()
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m service.topology",
        description="docker/compose.yaml's topology as local processes",
    )
    sub = parser.add_subparsers(dest="cmd", required=True)
    up = sub.add_parser("up", help="start the service, a Zenoh router, a scheduler and workers")
    up.add_argument("--dir", type=Path, default=Path("out") / "topology",
                    help="data and logs folder (default out/topology)")  # fmt: skip
    for opt, what in (("--http-port", "the service"), ("--zenoh-port", "the Zenoh router"),
                      ("--scheduler-port", "the Dask scheduler")):  # fmt: skip
        up.add_argument(opt, type=_port, default=0, help=f"port of {what} (default: a free one)")
    up.add_argument("--workers", type=_count, default=None,
                    help="Dask worker processes (default: the compose replicas)")  # fmt: skip
    up.add_argument("--api-key", default=None, help="FLEETSAFE_API_KEYS of the service")
    router = sub.add_parser("router", help="a Zenoh router (what zenohd is in compose)")
    router.add_argument("--listen", required=True, help="endpoint, e.g. tcp/127.0.0.1:7447")
    args = parser.parse_args(argv)
    if args.cmd == "router":
        return run_router(args.listen)
    try:
        topo = Topology(
            args.dir,
            http_port=args.http_port,
            zenoh_port=args.zenoh_port,
            scheduler_port=args.scheduler_port,
            workers=args.workers,
            api_key=args.api_key,
            variables=dict(os.environ),
        )
        _stop_on_sigterm()
        with topo:
            print(f"service   {topo.url}\nzenoh     {topo.zenoh_endpoint}\n"
                  f"dask      {topo.dask_address} ({topo.n_workers} workers)\n"
                  f"logs      {topo.logs}", flush=True)  # fmt: skip
            try:
                while all(p.poll() is None for p in topo.procs.values()):
                    time.sleep(0.5)
                dead = [n for n, p in topo.procs.items() if p.poll() is not None]
                print(f"stopping: {', '.join(dead)} exited", file=sys.stderr)
                return 1
            except KeyboardInterrupt:
                return 0
    except (TopologyError, KeyboardInterrupt) as exc:
        print(f"python -m service.topology: error: {exc}", file=sys.stderr)
        return 1


def _port(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer port") from None
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"{value} is outside 0..65535 (0: a free port)")
    return value


def _count(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if not 1 <= value <= 64:
        raise argparse.ArgumentTypeError(f"{value} is outside 1..64")
    return value


if __name__ == "__main__":
    raise SystemExit(main())
