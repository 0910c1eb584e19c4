"""Frames refused by signing: counted by why, summed up in one log line per interval."""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

from drivers.mavlink.receiver_config import ReceiverConfig
from drivers.mavlink.receiver_stats import ReceiverStats
from drivers.mavlink.signing import Verdict

log = logging.getLogger("drivers.mavlink.receiver")


class SigningRefusals:
    """The receiver's account of frames refused by signing.

    Parameters
    ----------
    config
        The receiver's settings (``endpoint``, ``signing_window_s``,
        ``signing_log_interval_s``).
    stats
        Counted in: ``unsigned``, ``bad_signature``, ``replayed``, ``outside_window``.
    clock
        Monotonic clock [s].
    """

    def __init__(
        self, config: ReceiverConfig, stats: ReceiverStats, clock: Callable[[], float]
    ) -> None:
        self.config = config
        self.stats = stats
        self._clock = clock
        # the refusals by signing last summed up in the log, and when
        self._refused_logged = (0, 0, 0, 0)
        self._refused_logged_at: float | None = None
        self._window_offset_s = 0.0  # of the newest frame refused as outside the window [s]
        #: Refusals not yet summed up in the log.
        self.pending = False

    def count(self, signing: Any, bad_sigs_before: int) -> None:
        """Count one frame the codec's signing check refused, by why.

        Parameters
        ----------
        signing
            The codec's signing state, right after the refusal.
        bad_sigs_before
            Its ``badsig_count`` before the frame was parsed.
        """
        stats = self.stats
        self.pending = True
        # pymavlink counts a refused signature block in badsig_count; the codec's check
        # leaves why in last_verdict (None: the signature itself is wrong)
        if signing.badsig_count <= bad_sigs_before:
            stats.unsigned += 1
        elif signing.last_verdict is Verdict.REPLAYED:
            stats.replayed += 1
        elif signing.last_verdict in (Verdict.TOO_OLD, Verdict.TOO_NEW):
            stats.outside_window += 1
            self._window_offset_s = signing.last_offset_s
        else:
            stats.bad_signature += 1

    def log(self) -> None:
        """One warning that sums up the frames refused by signing since the last one.

        At most one per ``signing_log_interval_s``, the first at once: a flood of replays or
        forgeries is counted frame by frame but costs one log line per interval.
        """
        st = self.stats
        counts = (st.unsigned, st.bad_signature, st.replayed, st.outside_window)
        last = self._refused_logged
        now = self._clock()
        since = self._refused_logged_at
        if since is not None and now - since < self.config.signing_log_interval_s:
            return
        self._refused_logged, self._refused_logged_at = counts, now
        self.pending = False
        new = [b - a for a, b in zip(last, counts, strict=True)]
        names = ("unsigned", "bad_signature", "replayed", "outside_window")
        detail = " ".join(f"{k}={v}" for k, v in zip(names, new, strict=True) if v)
        if new[3]:
            detail += (
                f" (newest {self._window_offset_s:+.1f} s from this end's clock,"
                f" window +-{self.config.signing_window_s:g} s)"
            )
        span = "" if since is None else f" in the last {now - since:.1f} s"
        log.warning(
            "IMU link %s: %d frames refused by signing%s: %s",
            self.config.endpoint,
            sum(new),
            span,
            detail,
        )
