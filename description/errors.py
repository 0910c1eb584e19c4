"""Errors raised while building the system description."""


class DescriptionError(ValueError):
    """A model parameter is invalid; the message names it in one line."""
