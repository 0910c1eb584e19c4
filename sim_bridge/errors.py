"""Errors of the virtual plant: one small hierarchy, each message one line."""


class PlantError(ValueError):
    """The plant cannot be built or driven as asked."""
