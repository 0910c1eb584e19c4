"""The service, by role: `daemon`, `telemetry` (the wire contract), `operator`, `desk`, `config`
and the command line (`cli`); wires the other packages."""
