"""The IMU samples' clocks, per sender and kind: fresh, stale, jumped or a reboot's new clock."""

from __future__ import annotations

from dataclasses import dataclass

from drivers.mavlink.receiver_config import ReceiverConfig
from drivers.mavlink.receiver_stats import ReceiverStats
from drivers.mavlink.samples import SampleKind


@dataclass
class SenderClock:
    """The trusted clock of one (sender, kind), and a candidate new clock after a jump.

    Attributes
    ----------
    boot_ms, rx
        ``time_boot_ms`` [ms] and receive time [s] of the newest accepted sample.
    candidate
        (time_boot_ms, receive time, consistent samples so far) of a new clock, or None.
    values, repeats
        The newest accepted values and how many accepted samples before it had the same.
    """

    boot_ms: int
    rx: float
    candidate: tuple[int, float, int] | None = None
    values: tuple[float, ...] = ()
    repeats: int = 0


class SenderClocks:
    """The trusted ``time_boot_ms`` clock of each (sender, kind) of an IMU link.

    Parameters
    ----------
    config
        The receiver's settings (``max_clock_jump_s``, ``max_clock_step_s``,
        ``reboot_confirm_samples``).
    stats
        Counted in: ``stale``, ``clock_jumps``, ``clock_resets``.
    """

    def __init__(self, config: ReceiverConfig, stats: ReceiverStats) -> None:
        self.config = config
        self.stats = stats
        # the trusted clock per sender (system, component) and kind
        self._clocks: dict[tuple[int, int], dict[SampleKind, SenderClock]] = {}

    def fresh(
        self, source: tuple[int, int], kind: SampleKind, time_boot_ms: int, received: float
    ) -> SenderClock | None:
        """The sender's clock if this sample continues it (or a confirmed new one), else None.

        Rules, with d = time_boot advance - receive-time advance since the newest accepted:
        behind by up to ``max_clock_jump_s``: stale (reordered, duplicate); d above
        ``max_clock_step_s``, or behind by more than ``max_clock_jump_s``: a jump, rejected and
        the start of a candidate clock, trusted after ``reboot_confirm_samples`` consistent
        samples if the old clock sends nothing meanwhile.
        """
        cfg = self.config
        clocks = self._clocks.get(source)
        if clocks is None:
            clocks = self._clocks[source] = {}
        clock = clocks.get(kind)
        if clock is None:
            clock = clocks[kind] = SenderClock(time_boot_ms, received)
            return clock
        if self.continues(clock.boot_ms, clock.rx, time_boot_ms, received):
            clock.boot_ms, clock.rx, clock.candidate = time_boot_ms, received, None
            return clock
        cand = clock.candidate
        if cand is not None and self.continues(cand[0], cand[1], time_boot_ms, received):
            count = cand[2] + 1
            if count >= cfg.reboot_confirm_samples:
                self.stats.clock_resets += 1  # a new clock (IMU reboot): forget the old ones
                clocks.clear()
                clock = clocks[kind] = SenderClock(time_boot_ms, received)
                return clock
            clock.candidate = (time_boot_ms, received, count)
            self.stats.clock_jumps += 1
            return None
        behind_s = (clock.boot_ms - time_boot_ms) / 1000.0
        if 0.0 <= behind_s <= cfg.max_clock_jump_s:
            self.stats.stale += 1
            return None
        clock.candidate = (time_boot_ms, received, 1)
        self.stats.clock_jumps += 1
        return None

    def continues(self, last_ms: int, last_rx: float, time_boot_ms: int, received: float) -> bool:
        """Newer than `last_ms` and ahead of it by at most the elapsed time + the step bound."""
        if time_boot_ms <= last_ms:
            return False
        lead = (time_boot_ms - last_ms) / 1000.0 - max(0.0, received - last_rx)
        return lead <= self.config.max_clock_step_s
