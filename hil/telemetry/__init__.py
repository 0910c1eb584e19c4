"""Telemetry and the operator interface over Eclipse Zenoh.

Modules, one concept each:

- `messages`: the messages, one `msgspec.Struct` each (the single definition of the wire format);
- `schema`: their encoder and validating decoder (MessagePack; JSON for recordings);
- `schema_doc`: the JSON Schemas and the tables of docs/telemetry.md, generated from them;
- `keys`: the key expressions ``hil/<platform_id>/...``;
- `settings`: `ZenohConfig`, the ``[telemetry]`` section (no physics: `hil.config` re-exports it);
- `session`: the zenoh configuration built from `ZenohConfig` (loopback by default);
- `snapshot`: what the control loop hands over (`CycleSnapshot`, `LifecycleEvent`), and the
  messages built from them by field name;
- `timing`: loop period statistics of one interval;
- `publisher`: `TelemetryService`, the never-blocking bridge from the loop to zenoh, with its
  `endpoints` (the session's publishers and queryables), `decimation` (of the state topic),
  `timing_report` and `status_report` (the ``hil.timing`` and ``hil.status`` messages) and
  `command_channel` (requests queued for the loop, each answered once);
- `auth`, `commands`: the signed command channel (HMAC envelopes, replay guard, checks,
  `PendingCommand`);
- `client`: subscribe, query, send commands;
- `recording`: MCAP recordings, CSV export;
- `live`: the text of the live view;
- `cli`: the ``hil telemetry``, ``record``, ``plot`` and ``command`` subcommands.
"""
