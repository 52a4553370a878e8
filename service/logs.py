"""Logging of the service: one JSON object per line (python-json-logger) or plain text.

Records carry their context as fields: ``campaign_id``, ``run_id``, ``run_key``, ``attempt``,
``duration_s`` [s], ``outcome``, ``key_id``, ... (passed as ``extra=``); JSON lines have
``time``, ``level``, ``logger`` and ``message`` besides. uvicorn's own loggers (server and
access log) go through the same handler.
"""

from __future__ import annotations

import logging
import sys
from typing import IO, Any

from pythonjsonlogger.json import JsonFormatter

LOGGER = "fleetsafe"
_UVICORN = ("uvicorn", "uvicorn.error", "uvicorn.access")
_TEXT = "%(asctime)s %(levelname)s %(name)s: %(message)s"


class _TextFormatter(logging.Formatter):
    """Plain text with the context fields appended as key=value."""

    _FIELDS = ("campaign_id", "run_id", "run_key", "attempt", "outcome", "duration_s", "error")

    def format(self, record: logging.LogRecord) -> str:
        text = super().format(record)
        ctx = [f"{k}={getattr(record, k)}" for k in self._FIELDS if hasattr(record, k)]
        return f"{text} [{' '.join(ctx)}]" if ctx else text


def configure_logging(
    fmt: str = "json", level: str = "INFO", stream: IO[str] | None = None
) -> None:
    """Send fleetsafe's and uvicorn's records to ``stream`` (stderr) as JSON lines or text."""
    handler = logging.StreamHandler(stream or sys.stderr)
    formatter: logging.Formatter
    if fmt == "json":
        formatter = JsonFormatter(
            "%(asctime)s %(levelname)s %(name)s %(message)s",
            rename_fields={"asctime": "time", "levelname": "level", "name": "logger"},
            timestamp=False,
        )
    else:
        formatter = _TextFormatter(_TEXT)
    handler.setFormatter(formatter)
    root = logging.getLogger()
    for h in list(root.handlers):
        if getattr(h, "_fleetsafe", False):
            root.removeHandler(h)
    handler._fleetsafe = True  # type: ignore[attr-defined]
    root.addHandler(handler)
    root.setLevel(level)
    for name in _UVICORN:
        lg = logging.getLogger(name)
        lg.handlers.clear()
        lg.propagate = True


def get_logger(name: str = LOGGER) -> logging.Logger:
    return logging.getLogger(name)


def ctx(**fields: Any) -> dict[str, Any]:
    """``extra=`` for a record: the fields that are not None."""
    return {k: v for k, v in fields.items() if v is not None}
