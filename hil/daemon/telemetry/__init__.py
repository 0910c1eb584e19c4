"""The daemon's side of the telemetry (the wire contract is `hil.telemetry`).

- `snapshot`: what the control loop hands over (`CycleSnapshot`, `LifecycleEvent`), and the
  messages built from them by field name;
- `timing`: loop period statistics of one interval;
- `publisher`: `TelemetryService`, the never-blocking bridge from the loop to zenoh, with its
  `endpoints` (the session's publishers and queryables), `decimation` (of the state topic),
  `timing_report` and `status_report` (the ``hil.timing`` and ``hil.status`` messages) and
  `command_channel` (requests queued for the loop, each answered once);
- `command_gate`: the signed commands' checks (`CommandGate`, `PendingCommand`).
"""
