"""Telemetry and the operator interface over Eclipse Zenoh.

Modules, one concept each:

- `schema`: the wire schema (single source of truth), encoder and validating decoder;
- `keys`: the key expressions ``hil/<platform_id>/...``;
- `settings`: `ZenohConfig`, the ``[telemetry]`` section (no physics: `hil.config` re-exports it);
- `session`: the zenoh configuration built from `ZenohConfig` (loopback by default);
- `snapshot`: what the control loop hands over (`CycleSnapshot`, `LifecycleEvent`);
- `payloads`: snapshots and events as payload maps;
- `timing`: loop period statistics of one interval;
- `publisher`: `TelemetryService`, the never-blocking bridge from the loop to zenoh;
- `auth`, `commands`: the signed command channel (HMAC envelopes, replay guard, checks,
  `PendingCommand`);
- `client`: subscribe, query, send commands;
- `recording`: MCAP recordings, CSV export;
- `live`: the text of the live view;
- `cli`: the ``hil telemetry``, ``record``, ``plot`` and ``command`` subcommands.
"""
