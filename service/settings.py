"""Service settings (pydantic-settings): environment variables prefixed FLEETSAFE_, or a TOML
file named by FLEETSAFE_CONFIG_FILE; validated at start-up with errors that name the variable."""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, Field, ValidationError, field_validator
from pydantic_core import PydanticCustomError
from pydantic_settings import BaseSettings, SettingsConfigDict

from service.cores import usable_cores


class SettingsError(ValueError):
    """Invalid settings; the message names the environment variable and the accepted range."""


DASK_SCHEMES = ("tcp", "tls", "ws", "wss", "ucx")
"""Schemes of a Dask scheduler address another process can connect to (none: tcp)."""
DASK_ADDRESS_FORM = (
    "tcp://HOST:PORT (or tls://, ws://, wss://, ucx://HOST:PORT, or a bare HOST:PORT), "
    "PORT from 1 to 65535, an IPv6 HOST in brackets ([::1])"
)
"""What FLEETSAFE_DASK_ADDRESS accepts, as error messages say it."""
_DASK_ADDRESS = re.compile(
    r"(?:[a-z]+://)?"
    r"(?P<host>\[[0-9A-Fa-f:.]+(?:%[\w.-]+)?\]|[A-Za-z0-9_](?:[A-Za-z0-9_.-]*[A-Za-z0-9_])?)"
    r":(?P<port>[0-9]{1,5})"
)


def check_dask_address(address: str) -> str:
    """``address`` if it has the form of a Dask scheduler address this service can connect to
    (`DASK_ADDRESS_FORM`); ValueError saying what is accepted if not. Connects to nothing."""
    m = _DASK_ADDRESS.fullmatch(address)
    scheme = address.partition("://")[0] if "://" in address else "tcp"
    if scheme == "inproc":
        raise ValueError(
            f"{address!r} is an in-process address, which only a scheduler inside this same "
            f"process could answer (the service starts none): use {DASK_ADDRESS_FORM}"
        )
    if m is None or scheme not in DASK_SCHEMES or not 1 <= int(m["port"]) <= 65535:
        raise ValueError(f"{address!r} is not a Dask scheduler address: use {DASK_ADDRESS_FORM}")
    return address


def _range_of(model: type[BaseModel], field: str) -> str | None:
    """The accepted range of a field's value ("LOW to HIGH"), or None when it has no bounds."""
    info = model.model_fields.get(field)
    if info is None:
        return None
    low = high = None
    for m in info.metadata:
        for attr in ("ge", "gt"):
            if getattr(m, attr, None) is not None:
                low = f"{getattr(m, attr):g}" + (" (excluded)" if attr == "gt" else "")
        for attr in ("le", "lt"):
            if getattr(m, attr, None) is not None:
                high = f"{getattr(m, attr):g}" + (" (excluded)" if attr == "lt" else "")
    if low is None and high is None:
        return None
    if high is None:
        return f"at least {low}"
    if low is None:
        return f"at most {high}"
    return f"{low} to {high}"


def error_lines(exc: ValidationError, model: type[BaseModel], prefix: str) -> list[str]:
    """One "VARIABLE: what is wrong" per error of ``exc`` (raised by ``model``, whose variables
    are ``prefix`` + the field name, upper case), with the accepted range of numeric fields."""
    lines = []
    for err in exc.errors():
        loc = [str(p) for p in err["loc"]]
        line = f"{(prefix + '_'.join(loc)).upper()}: {err['msg']}"
        accepted = _range_of(model, loc[0]) if loc else None
        if accepted is not None:
            line += f" (accepted: {accepted}; got {err.get('input')!r})"
        lines.append(line)
    return lines


class Settings(BaseSettings):
    """Configuration of the service and of `fleetsafe serve`."""

    model_config = SettingsConfigDict(env_prefix="FLEETSAFE_", extra="ignore", frozen=True)

    data_dir: Path = Path("fleetsafe-data")
    """Folder of the SQLite store and the API keys (`fleetsafe keys ...`)."""
    api_keys: str = ""
    """Comma-separated API keys, each optionally prefixed by its scope (``read:``, ``submit:``,
    ``admin:``; a bare key is admin). With none here and none created with `fleetsafe keys
    create`, an admin key is created at first start and printed once."""
    reads_need_key: bool = False
    """Reads (GET) also need an API key (scope read or higher)."""
    workers: Annotated[int, Field(ge=1, le=256)] = Field(default_factory=usable_cores)
    """Local worker processes running simulations in parallel (default: the cores this process
    may use, `service.cores.usable_cores`: its affinity, at most its cgroup CPU quota)."""
    dask_address: str | None = None
    """Dask scheduler (tcp://HOST:8786, `DASK_ADDRESS_FORM`); unset or empty: the local pool.
    Its form is checked here; `api.app.create_app` checks that a scheduler answers there."""
    max_runs: Annotated[int, Field(ge=1, le=1_000_000)] = 10_000
    """Largest campaign grid accepted [runs]."""
    max_body_bytes: Annotated[int, Field(ge=1024, le=100_000_000)] = 1_000_000
    """Largest request body accepted [bytes]."""
    max_attempts: Annotated[int, Field(ge=1, le=10)] = 3
    """Attempts per run before it is marked failed."""
    cors_origins: str = ""
    """Comma-separated origins allowed to call the API from a browser (CORS); empty: none."""
    dispatch: bool = True
    """Run the queued campaigns. False: this instance serves the API and queues campaigns but
    runs nothing (maintenance, or an API front end beside a dispatching instance)."""
    shutdown_grace_s: Annotated[float, Field(ge=0.0, le=3600.0)] = 8.0
    """On SIGTERM, how long running runs may take to finish before they are stopped and put
    back in the queue [s] (keep it below the supervisor's kill timeout, Docker's is 10 s)."""
    log_format: Literal["json", "text"] = "json"
    """Log lines as JSON objects (with campaign_id / run_id fields) or as plain text."""
    log_level: Literal["DEBUG", "INFO", "WARNING", "ERROR"] = "INFO"
    """Lowest level logged."""

    @field_validator("log_level", mode="before")
    @classmethod
    def _upper(cls, v: Any) -> Any:
        return v.upper() if isinstance(v, str) else v

    @field_validator("dask_address")
    @classmethod
    def _dask_address(cls, v: str | None) -> str | None:
        if v is None or not v.strip():
            return None
        try:
            return check_dask_address(v.strip())
        except ValueError as exc:
            # A custom error: its message is shown as is (no "Value error, " before it).
            raise PydanticCustomError("dask_address", "{reason}", {"reason": str(exc)}) from None

    def key_list(self) -> list[str]:
        return [k.strip() for k in self.api_keys.split(",") if k.strip()]

    def origin_list(self) -> list[str]:
        return [o.strip() for o in self.cors_origins.split(",") if o.strip()]


_ENVIRONMENT_ONLY = ("runs_per_process", "allocator")
"""Settings the run processes read from their environment (here, or on a Dask worker)."""


def _file_keys(data: dict[str, Any]) -> list[str]:
    """What is wrong with the keys of a settings file: one line per key it does not take."""
    from service.telemetry import TelemetrySettings

    takes = set(Settings.model_fields)
    out = []
    for key in data:
        if key in takes:
            continue
        if (
            key in _ENVIRONMENT_ONLY
            or key in TelemetrySettings.model_fields
            or key.startswith("assist_")
        ):
            out.append(
                f"{key!r} is read from the environment only: set FLEETSAFE_{key.upper()} there"
            )
        else:
            out.append(f"{key!r} is not a setting (the file takes: {', '.join(sorted(takes))})")
    return out


def load_settings(**overrides: Any) -> Settings:
    """Settings from the environment (and FLEETSAFE_CONFIG_FILE), then explicit overrides."""
    data: dict[str, Any] = {}
    path = os.environ.get("FLEETSAFE_CONFIG_FILE")
    if path:
        import tomllib

        try:
            data = tomllib.loads(Path(path).read_text())
        except (OSError, tomllib.TOMLDecodeError) as exc:
            raise SettingsError(f"FLEETSAFE_CONFIG_FILE={path}: cannot read it: {exc}") from None
    problems: list[str] = [f"FLEETSAFE_CONFIG_FILE={path}: {why}" for why in _file_keys(data)]
    data.update({k: v for k, v in overrides.items() if v is not None})
    settings: Settings | None = None
    try:
        settings = Settings(**data)
    except ValidationError as exc:
        problems += error_lines(exc, Settings, "FLEETSAFE_")
    # Read where runs run (here, or on Dask workers), by each run's process: checked at start
    # too, so that a bad value stops the start instead of failing every run.
    from service.allocator import AllocatorError, library
    from service.run_process import RunFailed, runs_per_process

    try:
        runs_per_process()
    except RunFailed as exc:
        problems.append(str(exc))
    try:
        library()  # FLEETSAFE_ALLOCATOR
    except AllocatorError as exc:
        problems.append(str(exc))
    from service.telemetry import TelemetrySettings  # FLEETSAFE_TELEMETRY, _ZENOH_*, ...

    try:
        TelemetrySettings()
    except ValidationError as exc:
        problems += error_lines(exc, TelemetrySettings, "FLEETSAFE_")
    if any(k.upper().startswith("FLEETSAFE_ASSIST_") for k in os.environ):
        from service.assist_config import assist_settings_problems

        problems += assist_settings_problems()
    if problems or settings is None:
        raise SettingsError("invalid settings: " + "; ".join(problems))
    return settings
