"""The daemon's counter registry: each part registers its own counters, the status reads them."""

from __future__ import annotations

from collections.abc import Callable, Mapping

#: A part's counters: name -> cumulative count, read when the status asks.
CounterSource = Callable[[], Mapping[str, int]]


class CounterRegistry:
    """Every cumulative counter of the daemon, flat, from the parts that registered them."""

    def __init__(self) -> None:
        self._sources: list[CounterSource] = []

    def register(self, source: CounterSource) -> None:
        """Read `source` in every `collect` (after the sources registered before it)."""
        self._sources.append(source)

    def collect(self) -> dict[str, int]:
        """The counters of every registered part (a later part's name wins a clash)."""
        out: dict[str, int] = {}
        for source in self._sources:
            out.update(source())
        return out
