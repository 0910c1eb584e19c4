"""The robust law's gains scheduled on the identified wire length.

The robust law's gains (`controller.robust`, Theorem 2's D, D_c, K_c, D_m, K_m) are chosen for
the whole uncertainty box (`controller.robust_tuning.UncertaintySet`), whose slowest plants are
the long-wire ones: the box's gains give up speed on every plant for them. The online identifier
(`controller.identification`) measures the wire, with its 1-sigma, while the platform flies. A
schedule entry is a gain set tuned and proven stable (`hil analyze --wire LO HI`) for the box
with the wire narrowed to [LO, HI] (fractions of the model's wire) and every other parameter
still at its full bounds. The schedule flies an entry only while the interval the wire can be
in lies inside the entry's:

    I = [w_hat - n sigma - m, w_hat + n sigma + m]  intersected with the box's own wire bounds,

with ``w_hat`` the identified wire's deviation from the model's and ``sigma`` its 1-sigma (both
relative), n = `ScheduleConfig.sigmas`, and ``m`` what the identifier cannot tell from a change
of the wire: the CoM depth the other parameters move
(`controller.robust_tuning.UncertaintySet.com_depth_margin`) and, much larger, the error a
wrong mass of the arm or of the rest causes in the identified depth
(`UncertaintySet.identifier_bias`: the identifier reads the depth from the tilt's response to
the arm's CoM motion as the model has it). Both are taken over the masses as well as they are
known (`ScheduleConfig.masses_known`). With the box's own 10 % that error is up to 15 % of the
wire, wider than any entry: an unweighed platform flies the box's gains throughout. Weighed to
1 %, ``m`` is 1.4 %.

Selection, per estimate:

- the candidate is the narrowest entry that contains I (none: the box's own gains);
- the flown entry is left at once when it no longer contains I (to the candidate);
- a narrower candidate is taken only once it has been the candidate for `ScheduleConfig.dwell`
  seconds, so that the gains change at most once per dwell and only towards what a settled
  estimate shows.

Why that stays stable: each entry's loop is exponentially stable on every plant of its own box
(`tests/controller/test_gain_schedule.py` analyses each shipped entry), the true plant lies in
the flown entry's box whenever the identifier's interval covers the true wire, and a switched
system of stable modes is stable when the switches are slow enough (the dwell time condition of
Hespanha & Morse 1999, "Stability of switched systems with average dwell-time"). The dwell here
(10 s) is long against the loops' own decay (the slowest entry's time constant is about a
minute: the condition is met by the switches being few, at most one per entry while the
estimate tightens, not by the dwell alone). A switch is bumpless: the integrals are rescaled so
that their effort does not jump (`RobustDampingController.use_gains`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

#: The gains an entry sets (the rest stay the box's).
SCHEDULED_GAINS = ("D", "D_c", "K_c", "D_m", "K_m")
#: A weight the arm carries beyond this [kg] (its disturbance observer's reading) is missing
#: from the identifier's model of the CoM: the schedule flies the box's gains meanwhile, and the
#: identifier starts again when it is picked up and when it is set down.
CARRIED_LIMIT = 0.25


@dataclass(frozen=True)
class ScheduleEntry:
    """One gain set and the wire interval it is proven stable on.

    Attributes
    ----------
    wire
        (lower, upper) bounds of the wire length as fractions of the model's (``(-0.1, 0.0)``).
    gains
        The `SCHEDULED_GAINS` of this set (a number or an (x, y) pair each).
    """

    wire: tuple[float, float]
    gains: Mapping[str, Any]

    @property
    def width(self) -> float:
        """The interval's width (fraction of the model's wire)."""
        return self.wire[1] - self.wire[0]

    def contains(self, lo: float, hi: float) -> bool:
        """Whether [lo, hi] (fractions) lies inside this entry's interval."""
        return self.wire[0] <= lo and hi <= self.wire[1]


#: The shipped entries: `hil tune --law robust --wire LO HI --evaluations 100` from the box's
#: gains, each stable on its box (`hil analyze --wire LO HI`; docs/control.md has the rates).
DEFAULT_ENTRIES = (
    ScheduleEntry(
        wire=(-0.10, 0.0),
        gains={"D": 0.9985, "D_c": [46.04, 23.13], "K_c": 50.2, "D_m": 0.9987, "K_m": 0.4062},
    ),
    ScheduleEntry(
        wire=(-0.05, 0.05),
        gains={"D": 0.9969, "D_c": [37.69, 24.74], "K_c": 71.18, "D_m": 0.9977, "K_m": 0.3473},
    ),
    ScheduleEntry(
        wire=(0.0, 0.10),
        gains={"D": 0.9973, "D_c": [10.38, 10.36], "K_c": 76.25, "D_m": 1.0, "K_m": 0.4475},
    ),
)


@dataclass(frozen=True)
class ScheduleConfig:
    """The schedule's settings (the config's ``[schedule]``).

    Attributes
    ----------
    entries
        The gain sets, each with its wire interval.
    sigmas
        How many 1-sigma of the identified wire the interval spans either side.
    dwell
        A narrower entry is taken once it has been the candidate this long [s].
    masses_known
        How well the masses of the arm, the platform and the moving masses are known (a
        fraction): they bias the identified wire (`GainSchedule` margin).
    prior
        The box's own wire bounds (fractions): the interval never reaches beyond them.
    """

    entries: Sequence[ScheduleEntry] = DEFAULT_ENTRIES
    sigmas: float = 3.0
    dwell: float = 10.0
    masses_known: float = 0.10
    prior: tuple[float, float] = (-0.10, 0.10)


@dataclass
class GainSchedule:
    """Which entry flies, from the identified wire (module docstring).

    Parameters
    ----------
    config
        The entries and the selection's settings.
    model_wire
        The model's wire length [m].
    margin
        What the identified wire cannot tell from the other parameters, as a fraction of the
        model's wire: the CoM depth they move and the identifier's bias from the masses
        (`controller.robust_tuning.UncertaintySet.com_depth_margin` plus `identifier_bias`).
    box_gains
        Every gain of the robust law as the box's set has it (`gains` completes an entry's).
    """

    config: ScheduleConfig
    model_wire: float
    margin: float
    box_gains: Mapping[str, Any]
    #: the flown entry's index in `config.entries` (None: the box's own gains)
    active: int | None = None
    switches: int = 0
    #: the interval of the last estimate (fractions), None before one
    interval: tuple[float, float] | None = None
    _candidate: int | None = None
    _since: float = field(default=-math.inf)

    def wire_interval(self, wire: float, sigma: float) -> tuple[float, float]:
        """The interval the wire can be in, I (module docstring), as fractions of the model's,
        for the identified `wire` [m] and its 1-sigma `sigma` [m]."""
        w = wire / self.model_wire - 1.0
        half = self.config.sigmas * sigma / self.model_wire + self.margin
        lo, hi = self.config.prior
        return max(w - half, lo), min(w + half, hi)

    def _best(self, lo: float, hi: float) -> int | None:
        """The narrowest entry containing [lo, hi] (ties: the one centred nearest)."""
        mid = 0.5 * (lo + hi)
        fits = [
            (e.width, abs(0.5 * (e.wire[0] + e.wire[1]) - mid), i)
            for i, e in enumerate(self.config.entries)
            if e.contains(lo, hi)
        ]
        return min(fits)[2] if fits else None

    def _width(self, index: int | None) -> float:
        return math.inf if index is None else self.config.entries[index].width

    def follow(self, t: float, wire: float, sigma: float) -> bool:
        """Take one estimate (time `t` [s], the identified `wire` and its 1-sigma [m]); True
        when the flown entry changed (`active`)."""
        if not (math.isfinite(wire) and math.isfinite(sigma) and sigma >= 0.0):
            return False
        lo, hi = self.interval = self.wire_interval(wire, sigma)
        # an estimate that the box's bounds cut to nothing contradicts the box: no entry holds
        best = self._best(lo, hi) if lo <= hi else None
        if best != self._candidate:
            self._candidate, self._since = best, t
        flown = self.active
        if flown is not None and (lo > hi or not self.config.entries[flown].contains(lo, hi)):
            new = best  # its box no longer holds what the wire can be: leave at once
        elif self._width(best) < self._width(flown) and t - self._since >= self.config.dwell:
            new = best
        else:
            return False
        if new == flown:
            return False
        self.active = new
        self.switches += 1
        return True

    def release(self) -> bool:
        """Go back to the box's gains now (the estimate no longer describes the plant); True
        when an entry was flown."""
        self._candidate, self._since = None, -math.inf
        self.interval = None
        if self.active is None:
            return False
        self.active = None
        self.switches += 1
        return True

    def can_fly(self) -> bool:
        """Whether some estimate could ever fit an entry: its interval is at least twice the
        margin wide (once the box's bounds cut it, the margin once)."""
        lo, hi = self.config.prior
        for e in self.config.entries:
            for w in (e.wire[0], e.wire[1], 0.5 * (e.wire[0] + e.wire[1])):
                if e.contains(max(w - self.margin, lo), min(w + self.margin, hi)):
                    return True
        return False

    def gains(self) -> dict[str, Any]:
        """Every gain of the law for the flown entry (the box's own where none flies)."""
        out = dict(self.box_gains)
        if self.active is not None:
            out.update(self.config.entries[self.active].gains)
        return out

    def flown_wire(self) -> tuple[float, float]:
        """The wire interval the flown gains are proven on (fractions; the box's own)."""
        return self.config.prior if self.active is None else self.config.entries[self.active].wire

    def describe(self) -> str:
        """One line: the flown entry's interval, or the box's."""
        lo, hi = self.flown_wire()
        span = f"wire {lo * 100:+g} % to {hi * 100:+g} %"
        return f"the box's gains ({span})" if self.active is None else f"the gains for {span}"
