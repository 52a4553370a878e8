"""Build the fleetsafe SUMO networks from their plain-XML sources.

Every network lives in ``sumo_nets/<name>/`` as plain-XML sources (``<name>.nod.xml``,
``<name>.edg.xml`` and, where needed, ``.typ.xml``, ``.con.xml`` and ``.tll.xml``) next to the
generated ``<name>.net.xml``, which is committed so that SUMO can run without a build step.

Usage::

    python -m sumo_nets.build [NAME ...] [--force] [--check] [--output-dir DIR]
    python sumo_nets/build.py [NAME ...] [--force] [--check] [--output-dir DIR]

netconvert is the binary shipped with the ``eclipse-sumo`` Python package
(``sumo.SUMO_HOME/bin/netconvert``); ``$SUMO_HOME/bin`` and ``$PATH`` are fallbacks.

Reproducibility: netconvert always writes a ``<!-- generated on <timestamp> ... -->`` header
that also lists the options it was called with. The sources are therefore copied to a scratch
directory and netconvert runs there with bare file names, so the header is identical on every
machine except for the timestamp. When a rebuild yields a network equal to the existing file in
everything but that timestamp line, the existing file is kept (only its mtime is refreshed), so
rebuilding never leaves a spurious diff in git.
"""

from __future__ import annotations

import argparse
import functools
import logging
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

__all__ = [
    "NETS_DIR",
    "NETWORKS",
    "NetconvertError",
    "build_network",
    "find_netconvert",
    "is_stale",
    "main",
    "netconvert_command",
    "nets_equivalent",
    "network_path",
    "source_files",
]

logger = logging.getLogger(__name__)

NETS_DIR: Path = Path(__file__).resolve().parent
"""Folder holding one sub-folder of plain-XML sources per network."""

NETWORKS: tuple[str, ...] = ("motorway3", "motorway2_onramp", "arterial")
"""Names of all networks; ``sumo_nets/<name>/<name>.net.xml`` is the built network."""

# Plain-XML source suffixes and the netconvert option that reads them, in command-line order.
_SOURCE_OPTIONS: tuple[tuple[str, str], ...] = (
    (".typ.xml", "--type-files"),
    (".nod.xml", "--node-files"),
    (".edg.xml", "--edge-files"),
    (".con.xml", "--connection-files"),
    (".tll.xml", "--tllogic-files"),
)

# Options shared by all networks: keep the node coordinates of the sources (x = distance along
# the road) and never build U-turn connections.
_COMMON_OPTIONS: tuple[str, ...] = (
    "--offset.disable-normalization",
    "true",
    "--no-turnarounds",
    "true",
)

# Extra options per network (none needed so far; the sources carry all the details).
_NETWORK_OPTIONS: dict[str, tuple[str, ...]] = {name: () for name in NETWORKS}

_HEADER_PREFIX = "<!-- generated on "


class NetconvertError(RuntimeError):
    """netconvert failed; the message carries its exit status and output."""

    def __init__(self, name: str, returncode: int, output: str) -> None:
        self.name = name
        self.returncode = returncode
        self.output = output
        super().__init__(
            f"netconvert failed for network {name!r} (exit status {returncode}):\n{output.strip()}"
        )


def _executable(path: Path) -> Path:
    """Return *path* with the platform's executable suffix."""
    if os.name == "nt" and path.suffix.lower() != ".exe":
        return path.with_name(path.name + ".exe")
    return path


@functools.cache
def find_netconvert() -> Path:
    """Locate the netconvert binary.

    The ``eclipse-sumo`` package is preferred (``sumo.SUMO_HOME/bin``); ``$SUMO_HOME/bin`` and
    ``$PATH`` are used when that package is not installed.

    Raises:
        FileNotFoundError: if no netconvert binary can be found.
    """
    candidates: list[Path] = []
    try:
        import sumo  # the eclipse-sumo wheel; importing it sets SUMO_HOME if unset
    except ImportError:
        pass
    else:
        home = getattr(sumo, "SUMO_HOME", None)
        if home:
            candidates.append(_executable(Path(home) / "bin" / "netconvert"))
    if os.environ.get("SUMO_HOME"):
        candidates.append(_executable(Path(os.environ["SUMO_HOME"]) / "bin" / "netconvert"))
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    on_path = shutil.which("netconvert")
    if on_path:
        return Path(on_path)
    raise FileNotFoundError(
        "netconvert not found: install the 'eclipse-sumo' package or set SUMO_HOME"
    )


def _check_name(name: str) -> None:
    if name not in NETWORKS:
        raise ValueError(f"unknown network {name!r}; known networks: {', '.join(NETWORKS)}")


def source_files(name: str) -> list[Path]:
    """Return the plain-XML source files of network *name* in netconvert order."""
    _check_name(name)
    folder = NETS_DIR / name
    files = [folder / f"{name}{suffix}" for suffix, _ in _SOURCE_OPTIONS]
    found = [path for path in files if path.is_file()]
    if not any(path.name.endswith((".nod.xml", ".edg.xml")) for path in found):
        raise FileNotFoundError(f"no node/edge sources for network {name!r} in {folder}")
    return found


def netconvert_command(name: str, output_name: str | None = None) -> list[str]:
    """Return the netconvert arguments (without the binary) building network *name*.

    Sources and output are given as bare file names: the command is meant to run in a folder
    that holds copies of the sources (see :func:`build_network`).
    """
    names = {path.name for path in source_files(name)}
    args: list[str] = []
    for suffix, option in _SOURCE_OPTIONS:
        file_name = f"{name}{suffix}"
        if file_name in names:
            args += [option, file_name]
    args += ["--output-file", output_name or f"{name}.net.xml"]
    args += [*_COMMON_OPTIONS, *_NETWORK_OPTIONS[name]]
    return args


def _dependencies(name: str) -> list[Path]:
    """Files whose change makes the built network stale: the sources and this script."""
    return [*source_files(name), Path(__file__).resolve()]


def is_stale(name: str, net_file: Path | None = None) -> bool:
    """Tell whether *net_file* (default: the committed net) is missing or older than a source."""
    target = net_file if net_file is not None else NETS_DIR / name / f"{name}.net.xml"
    if not target.is_file():
        return True
    built = target.stat().st_mtime_ns
    return any(dep.stat().st_mtime_ns > built for dep in _dependencies(name))


def _content_lines(path: Path) -> list[str]:
    """Lines of a net file without netconvert's ``generated on <timestamp>`` line."""
    with path.open(encoding="utf-8") as stream:
        return [line for line in stream if not line.startswith(_HEADER_PREFIX)]


def nets_equivalent(first: Path, second: Path) -> bool:
    """Tell whether two net files differ at most in netconvert's timestamp line."""
    return _content_lines(first) == _content_lines(second)


def _install(built: Path, target: Path, newest_source_ns: int) -> None:
    """Move *built* to *target* atomically, keeping *target* if only the timestamp differs.

    The mtime of *target* is set to at least *newest_source_ns*, so that the net is not stale
    afterwards even if a source carries a timestamp from the future (clock skew).
    """
    target.parent.mkdir(parents=True, exist_ok=True)
    if not (target.is_file() and nets_equivalent(built, target)):
        partial = target.with_name(f".{target.name}.{os.getpid()}.partial")
        try:
            shutil.copyfile(built, partial)
            os.replace(partial, target)
        finally:
            partial.unlink(missing_ok=True)
    stamp = max(time.time_ns(), newest_source_ns)
    os.utime(target, ns=(stamp, stamp))


def build_network(name: str, force: bool = False, output_dir: Path | str | None = None) -> Path:
    """Build ``<name>.net.xml`` from the plain-XML sources of network *name*.

    Args:
        name: one of :data:`NETWORKS`.
        force: rebuild even if the net file is newer than all sources.
        output_dir: folder for the net file; default ``sumo_nets/<name>/`` (the committed file).

    Returns:
        Path of the built (or already up-to-date) net file.

    Raises:
        ValueError: if *name* is not a known network.
        NetconvertError: if netconvert exits with an error.
    """
    _check_name(name)
    folder = Path(output_dir) if output_dir is not None else NETS_DIR / name
    target = folder / f"{name}.net.xml"
    if not force and not is_stale(name, target):
        logger.debug("%s is up to date", target)
        return target
    command = [str(find_netconvert()), *netconvert_command(name)]
    with tempfile.TemporaryDirectory(prefix=f"fleetsafe-{name}-") as scratch:
        stage = Path(scratch)
        for source in source_files(name):
            shutil.copyfile(source, stage / source.name)
        logger.debug("running %s in %s", " ".join(command), stage)
        result = subprocess.run(
            command,
            cwd=stage,
            capture_output=True,
            text=True,
            check=False,
            stdin=subprocess.DEVNULL,
        )
        output = "\n".join(part.strip() for part in (result.stdout, result.stderr) if part.strip())
        built = stage / f"{name}.net.xml"
        if result.returncode != 0 or not built.is_file():
            raise NetconvertError(name, result.returncode, output)
        for line in result.stderr.splitlines():
            if line.strip():
                logger.warning("netconvert (%s): %s", name, line.strip())
        _install(built, target, max(dep.stat().st_mtime_ns for dep in _dependencies(name)))
    logger.info("built %s", target)
    return target


def network_path(name: str) -> Path:
    """Return the path of the committed net file of *name*, (re)building it if missing or stale."""
    return build_network(name, force=False)


def _parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="python -m sumo_nets.build",
        description="Build the fleetsafe SUMO networks from their plain-XML sources.",
    )
    parser.add_argument(
        "names",
        nargs="*",
        metavar="NAME",
        help=f"networks to build (default: all of {', '.join(NETWORKS)})",
    )
    parser.add_argument(
        "--force", action="store_true", help="rebuild even if the net file is up to date"
    )
    parser.add_argument(
        "--check",
        action="store_true",
        help="rebuild into a scratch folder and fail if a committed net file differs",
    )
    parser.add_argument(
        "--output-dir", type=Path, default=None, help="write the net files here instead"
    )
    args = parser.parse_args(argv)
    unknown = [name for name in args.names if name not in NETWORKS]
    if unknown:
        parser.error(f"unknown network(s): {', '.join(unknown)} (known: {', '.join(NETWORKS)})")
    return args


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point; returns the process exit status."""
    args = _parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s: %(message)s")
    status = 0
    for name in args.names or NETWORKS:
        try:
            if args.check:
                with tempfile.TemporaryDirectory(prefix="fleetsafe-check-") as scratch:
                    fresh = build_network(name, force=True, output_dir=scratch)
                    committed = NETS_DIR / name / fresh.name
                    if committed.is_file() and nets_equivalent(fresh, committed):
                        print(f"{name}: {committed} matches its sources")
                    else:
                        print(f"{name}: {committed} is missing or out of date", file=sys.stderr)
                        status = 1
                continue
            stale = args.force or is_stale(
                name, None if args.output_dir is None else args.output_dir / f"{name}.net.xml"
            )
            path = build_network(name, force=args.force, output_dir=args.output_dir)
            print(f"{name}: {'built' if stale else 'up to date'} {path}")
        except (NetconvertError, FileNotFoundError) as error:
            print(f"error: {error}", file=sys.stderr)
            status = 1
    return status


if __name__ == "__main__":
    sys.exit(main())
