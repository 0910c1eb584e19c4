"""The controller daemon: fixed-rate loop, lifecycle, systemd notify and watchdog, safe stop."""
