"""Errors of the service and the command line: one small hierarchy, each message one line."""


class HilError(Exception):
    """Base of the errors `hil` reports to the user as one line (exit status 2)."""


class ConfigError(HilError, ValueError):
    """The configuration (file or command-line argument) is invalid; names the field."""


class UsageError(HilError, ValueError):
    """A command-line argument is malformed."""
