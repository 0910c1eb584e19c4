"""Errors of the control package: one small hierarchy, each message one line."""


class ControllerError(ValueError):
    """Base of every error raised by `controller`."""


class ModelError(ControllerError):
    """The dynamics model cannot be built or evaluated."""


class EquilibriumError(ControllerError):
    """No balancing mass position exists within the rails for the requested arm posture."""


class GainError(ControllerError):
    """A gain is missing, of the wrong shape, or violates the law's structure."""


class UnknownLawError(ControllerError):
    """The requested control law is not one of the known names."""
