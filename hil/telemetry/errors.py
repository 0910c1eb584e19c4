"""Errors of the telemetry, both sides: a small hierarchy under `hil.errors.HilError`.

Every message is one line, so that ``hil`` prints it as ``hil: error: ...`` without a traceback.

- `TelemetryError`: zenoh could not be opened, nothing answered, a recording is unreadable.
- `SchemaError`: a payload does not match `hil.telemetry.schema` (names the field).
"""

from __future__ import annotations

from hil.errors import HilError


class TelemetryError(HilError):
    """Telemetry could not do what was asked (session, query, recording); one line."""


class SchemaError(TelemetryError, ValueError):
    """A payload does not match the telemetry schema; the message names the field."""
