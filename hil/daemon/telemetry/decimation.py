"""The state topic's decimation: the cycles published, at the state rate in controller time."""

from __future__ import annotations

#: Controller-time slack of the decimation [s].
DECIMATION_SLACK = 1e-6


class StateDecimation:
    """Passes one cycle per ``1 / rate_hz`` of controller time (`due`).

    Parameters
    ----------
    rate_hz
        The state topic's rate [Hz].
    """

    def __init__(self, rate_hz: float) -> None:
        self._dt = 1.0 / rate_hz
        self._next: float | None = None  # controller time of the next cycle due [s]

    def due(self, t: float, previous: float | None) -> bool:
        """Whether the cycle at controller time `t` [s] is published; `previous` is the
        previous cycle's time (None for the first). Time going backwards (a restarted plant)
        restarts the decimation."""
        nxt = self._next
        restart = nxt is None or (previous is not None and t < previous)
        if not restart and nxt is not None and t + DECIMATION_SLACK < nxt:
            return False
        nxt = (t if restart or nxt is None else nxt) + self._dt
        self._next = nxt if nxt > t else t + self._dt
        return True
