"""Service settings (pydantic-settings): environment variables prefixed FLEETSAFE_, or a TOML
file named by FLEETSAFE_CONFIG_FILE; validated at start-up with errors that name the variable."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Field, ValidationError, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict


class SettingsError(ValueError):
    """Invalid settings; the message names the environment variable and the accepted range."""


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
    workers: Annotated[int, Field(ge=1, le=256)] = max(1, os.cpu_count() or 1)
    """Local worker processes running simulations in parallel."""
    dask_address: str | None = None
    """Dask scheduler (tcp://HOST:8786); unset: the local pool."""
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

    def key_list(self) -> list[str]:
        return [k.strip() for k in self.api_keys.split(",") if k.strip()]

    def origin_list(self) -> list[str]:
        return [o.strip() for o in self.cors_origins.split(",") if o.strip()]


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
    data.update({k: v for k, v in overrides.items() if v is not None})
    from service.run_process import RunFailed, runs_per_process

    try:
        runs_per_process()  # read where runs run (here, or on Dask workers): checked at start too
    except RunFailed as exc:
        raise SettingsError(f"invalid settings: {exc}") from None
    try:
        return Settings(**data)
    except ValidationError as exc:
        msgs = []
        for err in exc.errors():
            name = "FLEETSAFE_" + "_".join(str(p) for p in err["loc"]).upper()
            msgs.append(f"{name}: {err['msg']}")
        raise SettingsError("invalid settings: " + "; ".join(msgs)) from None
