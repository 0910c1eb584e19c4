"""MAVLink 2 signing: a timestamp that follows the clock, and one rule for accepting a stream.

MAVLink 2 message signing stamps each signed frame with a 48-bit timestamp in 10 us units since
2015-01-01 00:00 UTC; a receiver keeps the newest timestamp of each stream (link id, system,
component) and refuses a frame that is not newer, which is what stops replays. Two of the
spec's rules matter across restarts, and pymavlink 2.4 follows neither:

- **The sender's timestamp follows its clock**: each frame carries max(previous + 1, now).
  pymavlink sets the timestamp from the clock once, when signing is enabled, and adds 1 per
  frame: at 200 frames/s that is 2 ms of timestamp per second, so after a minute of streaming
  the frames look a minute old to any receiver that starts then, and it refuses them.
- **A receiver without history of a stream** accepts it only if its timestamp is near the
  receiver's clock. pymavlink accepts a new stream up to 60 s behind its own timestamp (the
  spec's bound), so a capture replayed into a freshly started receiver within that minute was
  accepted as new. Here the window is ``window_s`` (`DEFAULT_WINDOW_S`), both behind and
  ahead: a sender whose clock is off by more than the window is refused as well (a clock-skew
  fault to fix, not something to wait out).

`SigningState` holds both rules. It replaces a pymavlink codec's ``signing`` object
(`drivers.mavlink.dialect.new_codec`), so pymavlink's own packing and the fast codec
(`drivers.mavlink.fastcodec`) stamp the same clock-following timestamp, and both parsers ask
the same `SigningState.admit`.
"""

from __future__ import annotations

import enum
import math
import time
from collections.abc import Callable

from pymavlink.dialects.v20 import common as _common

#: 2015-01-01T00:00:00Z, the epoch of MAVLink 2 signing timestamps [s since the Unix epoch].
SIGNING_EPOCH_UNIX_S = 1420070400
#: Signing timestamp units per second (10 us units).
TICKS_PER_S = 100_000
#: Default window around this end's clock in which a new stream's timestamp must lie [s].
DEFAULT_WINDOW_S = 5.0


def signing_timestamp(unix_time_s: float | None = None) -> int:
    """MAVLink 2 signing timestamp of a time: 10 us units since 2015-01-01 UTC.

    Parameters
    ----------
    unix_time_s
        Seconds since the Unix epoch [s]; the wall clock (``time.time()``) when None.

    Returns
    -------
    int
        The timestamp [10 us], 0 for times before 2015.
    """
    now = time.time() if unix_time_s is None else unix_time_s
    return max(0, int((now - SIGNING_EPOCH_UNIX_S) * TICKS_PER_S))


class Verdict(enum.Enum):
    """Why the timestamp rule refused a correctly signed frame."""

    #: not newer than the newest of its stream: a replay or a reordered frame
    REPLAYED = "replayed"
    #: a new stream older than the window: an old capture, or a sender clock behind ours
    TOO_OLD = "too_old"
    #: a new stream further ahead than the window: a sender clock ahead of ours
    TOO_NEW = "too_new"


class SigningState(_common.MAVLinkSigning):  # type: ignore[misc]
    """pymavlink's signing state, with a clock-following timestamp and a windowed new stream.

    Parameters
    ----------
    clock
        Wall clock [s since the Unix epoch]; `time.time` unless a test injects one.
    window_s
        Largest distance of a new stream's timestamp from `clock`, either way [s].

    Attributes
    ----------
    last_verdict
        Why the last refused frame was refused (what a receiver counts it as); None after a
        wrong signature (set by the codec's check, `drivers.mavlink.dialect`).
    last_offset_s
        That frame's timestamp minus this end's clock [s] (how far off a refused new stream
        was).

    Notes
    -----
    Reading ``timestamp`` gives max(stored, now): pymavlink's packer reads it, signs with it
    and writes back the value + 1, so every frame carries max(previous + 1, now) and
    timestamps never repeat, even at more frames per 10 us than the clock ticks.
    """

    def __init__(
        self, clock: Callable[[], float] = time.time, window_s: float = DEFAULT_WINDOW_S
    ) -> None:
        if not (isinstance(window_s, int | float) and math.isfinite(window_s) and window_s > 0):
            raise ValueError(f"signing window must be a positive number [s], got {window_s!r}")
        self._clock = clock
        self._stored = 0
        super().__init__()
        self.window_s = float(window_s)
        self._window = round(float(window_s) * TICKS_PER_S)
        self.last_verdict: Verdict | None = None
        self.last_offset_s = 0.0

    @property
    def timestamp(self) -> int:
        """The timestamp the next signed frame gets: max(stored, now) [10 us]."""
        now = signing_timestamp(self._clock())
        return self._stored if self._stored > now else now

    @timestamp.setter
    def timestamp(self, value: int) -> None:
        self._stored = int(value)

    def admit(self, stream: tuple[int, int, int], timestamp: int) -> bool:
        """The rule for a correctly signed frame of `stream` (link id, system, component).

        True: it is newer than the newest of its stream, or its stream is new and it lies
        within the window of this end's clock; it is then recorded as its stream's newest, and
        this end's own timestamp becomes max(its own, the frame's) as the spec asks, so that
        what this end sends next is not older than what it has seen. False: refused, nothing
        recorded, why in `last_verdict` (and the frame's offset in `last_offset_s`).
        """
        streams = self.stream_timestamps
        last = streams.get(stream)
        if last is not None:
            if timestamp <= last:
                return self._refuse(Verdict.REPLAYED, timestamp)
        else:
            now = signing_timestamp(self._clock())
            if timestamp < now - self._window:
                return self._refuse(Verdict.TOO_OLD, timestamp)
            if timestamp > now + self._window:
                return self._refuse(Verdict.TOO_NEW, timestamp)
        streams[stream] = timestamp
        if timestamp > self._stored:
            self._stored = timestamp
        return True

    def _refuse(self, verdict: Verdict, timestamp: int) -> bool:
        self.last_verdict = verdict
        self.last_offset_s = (timestamp - signing_timestamp(self._clock())) / TICKS_PER_S
        return False
