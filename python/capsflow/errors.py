"""The exceptions of capsflow.

Every error of the Rust side reaches Python as one of these (a Rust panic included: it
becomes :class:`CapsflowError` with a message saying it is a bug); nothing else escapes.
"""

from __future__ import annotations

import json
import re
from typing import Any, Dict, Optional

__all__ = ["CapsflowError", "ConfigError", "InstabilityError"]


class CapsflowError(RuntimeError):
    """Any error of a capsflow run: an unreadable file, a damaged checkpoint, a failed sweep
    point, an internal error. The message is the whole chain, as the CLI prints it."""


class ConfigError(CapsflowError, ValueError):
    """A configuration that cannot be run: an unknown key, a wrong type, a value out of range,
    capsules placed too close to a wall or to each other.

    ``key`` is the dotted configuration key the message names (``"domain.tau"``), or None
    where the message names none (a file that is not TOML)."""

    key: Optional[str]

    def __init__(self, message: str) -> None:
        super().__init__(message)
        m = re.search(r"config key `([^`]*)`", message)
        self.key = m.group(1) if m else None


class InstabilityError(CapsflowError):
    """The run went unstable (``capsflow run`` exits with status 1 and the same message).

    The diagnostic fields are attributes: ``step``, ``time`` (in ``time_unit``, t/t* with
    capsules), ``quantity`` (what was measured), ``value``, ``limit`` (what is allowed),
    ``location`` (a dict: the cell, or the capsule and node with its position), ``cause``
    (what usually causes it), ``kind``, and ``snapshot`` (the folder of the diagnostic
    snapshot of the failing state, ``DIR/diagnostic``, or None) with ``snapshot_error``.
    ``fields`` holds them all as a dict."""

    step: int
    time: float
    time_unit: str
    quantity: str
    value: float
    limit: str
    location: Any
    cause: str
    kind: Any
    snapshot: Optional[str]
    snapshot_error: Optional[str]
    fields: Dict[str, Any]

    def __init__(self, message: str, fields_json: str = "{}") -> None:
        super().__init__(message)
        try:
            fields = json.loads(fields_json)
        except ValueError:
            fields = {}
        self.fields = fields
        for name in (
            "kind",
            "step",
            "time",
            "time_unit",
            "quantity",
            "value",
            "limit",
            "location",
            "cause",
            "snapshot",
            "snapshot_error",
        ):
            setattr(self, name, fields.get(name))
        if self.value is None:
            # JSON has no NaN: a non-finite value arrives as null
            self.value = float("nan")
