"""Plausibility of a drive's feedback: ranges, and each step against the velocities it reports.

A complete feedback set of one node (a mass, or the arm's seven joints) is plausible when every
position and velocity is inside its limits and, against the node's previous plausible set
``d`` samples earlier (``d`` from the 8-bit counters), each position moved as its velocities
say and each velocity changed no faster than the axis can accelerate::

    |x1 - x0 - (v0 + v1) / 2 * dt|  <= position_tolerance + a_max * dt^2 / 2
    |v1 - v0|                       <= velocity_tolerance + a_max * dt

for some dt in [d * sample_period / 2, 2 * d * sample_period] (the drive's sample period is
known only roughly). A forged frame that moves a mass 0.2 m in one sample, or claims the speed
that would explain it, fails one of them. The previous set stays the reference until a set
fits again, so one forged set does not move it; a counter restart starts afresh.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from drivers.can.frames import FeedbackFrame


@dataclass(frozen=True)
class AxisLimits:
    """What one feedback axis (a mass or a joint) can do.

    Attributes
    ----------
    position_min, position_max
        Plausible positions [m] or [rad] (the travel plus the end stop's compliance).
    max_velocity
        Largest plausible |velocity| [m/s] or [rad/s].
    max_acceleration
        Largest plausible |acceleration| [m/s^2] or [rad/s^2].
    position_tolerance, velocity_tolerance
        Slack of the step rules [m] or [rad], [m/s] or [rad/s].
    """

    position_min: float
    position_max: float
    max_velocity: float
    max_acceleration: float
    position_tolerance: float
    velocity_tolerance: float


class FeedbackPlausibility:
    """Checks complete feedback sets of each node against `AxisLimits` per frame name.

    Parameters
    ----------
    limits
        Frame name (``"MASS_X_STATE"``, ``"ARM_J3_STATE"``, ...) -> its axis's limits; frames
        without an entry are not checked.
    sample_period_s
        The drives' nominal sample period [s]; the step rules allow half to twice of it.
    window
        Largest counter advance ``d`` for which the step rules apply; a larger one (a long
        gap or a counter restart) checks only the ranges and takes the set as the new
        reference.

    Attributes
    ----------
    rejected
        Sets that failed, by reason: ``range``, ``velocity``, ``position_step``,
        ``velocity_step``.
    last_reason
        Why the newest failing set failed, e.g. ``"MASS_X_STATE position_step"``.
    """

    def __init__(
        self, limits: Mapping[str, AxisLimits], sample_period_s: float, window: int = 64
    ) -> None:
        if not sample_period_s > 0:
            raise ValueError(f"sample_period_s must be positive, got {sample_period_s!r}")
        self.limits = dict(limits)
        self.sample_period_s = float(sample_period_s)
        self.window = window
        self._refs: dict[str, tuple[int, float, float]] = {}  # seq, position, velocity
        self.rejected: dict[str, int] = {
            "range": 0,
            "velocity": 0,
            "position_step": 0,
            "velocity_step": 0,
        }
        self.last_reason = ""

    def check(self, seq: int, frames: Sequence[FeedbackFrame]) -> bool:
        """Whether the complete set `frames` with counter `seq` is plausible (then it is the
        new reference of its frames)."""
        limits, refs = self.limits, self._refs
        period, window = self.sample_period_s, self.window
        for f in frames:
            lim = limits.get(f.name)
            if lim is None:
                continue
            # inlined (one call per frame costs as much as the rules): range, speed, steps
            position, velocity = f.position, f.velocity
            if not lim.position_min <= position <= lim.position_max:
                reason = "range"
            elif abs(velocity) > lim.max_velocity:
                reason = "velocity"
            else:
                ref = refs.get(f.name)
                if ref is None:
                    continue
                ref_seq, ref_position, ref_velocity = ref
                d = (seq - ref_seq + 128) % 256 - 128  # seq_delta(seq, ref_seq)
                if not 1 <= d <= window:
                    continue  # a gap too long to judge, or a restart: only the ranges apply
                t_lo, t_hi = 0.5 * d * period, 2.0 * d * period
                a = lim.max_acceleration
                if abs(velocity - ref_velocity) > lim.velocity_tolerance + a * t_hi:
                    reason = "velocity_step"
                else:
                    mean_v = 0.5 * (ref_velocity + velocity)
                    moved = position - ref_position
                    # the smallest |moved - mean_v * dt| over dt in [t_lo, t_hi]
                    end_lo, end_hi = moved - mean_v * t_lo, moved - mean_v * t_hi
                    residual = 0.0 if end_lo * end_hi <= 0 else min(abs(end_lo), abs(end_hi))
                    if residual <= lim.position_tolerance + 0.5 * a * t_hi * t_hi:
                        continue
                    reason = "position_step"
            self.rejected[reason] += 1
            self.last_reason = f"{f.name} {reason}"
            return False
        for f in frames:
            if f.name in limits:
                refs[f.name] = (seq, f.position, f.velocity)
        return True
