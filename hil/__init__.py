"""The service: daemon, command line, configuration and telemetry; wires the other packages."""
