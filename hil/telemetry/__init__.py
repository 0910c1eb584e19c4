"""The telemetry's wire contract over Eclipse Zenoh: what the daemon and the operator tools share.

Modules, one concept each:

- `messages`: the messages, one `msgspec.Struct` each (the single definition of the wire format);
- `schema`: their encoder and validating decoder (MessagePack; JSON for recordings);
- `schema_doc`: the JSON Schemas and the tables of docs/telemetry.md, generated from them;
- `keys`: the key expressions ``hil/<platform_id>/...``;
- `settings`: `ZenohConfig`, the ``[telemetry]`` section (no physics: `hil.config` re-exports it);
- `session`: the zenoh configuration built from `ZenohConfig` (loopback by default);
- `auth`: the signed command channel's envelopes (HMAC, nonces, replay guard);
- `errors`: `TelemetryError`, `SchemaError`.

The daemon's side (the publisher, the command gate) is `hil.daemon.telemetry`; the operator's
tools (record, plot, live view, commands, Foxglove) are `hil.operator`.
"""
