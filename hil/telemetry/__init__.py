"""Telemetry and the operator interface over Eclipse Zenoh."""
