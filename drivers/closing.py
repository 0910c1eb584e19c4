"""`Closing`: the ``with`` statement for anything that has a `close`.

The drivers' endpoints, the telemetry service and recorder and the desk's network namespace
all hold an OS resource (a socket, a file, a process) that ``with`` must release however the
block ends; this is their one ``__enter__``/``__exit__``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from types import TracebackType
from typing import Self


class Closing(ABC):
    """``with obj:`` yields `obj` and calls its `close` on the way out, raised or not.

    A class that acquires its resource on entry (not in its constructor) overrides
    ``__enter__`` to acquire it and return ``self``.
    """

    __slots__ = ()

    @abstractmethod
    def close(self) -> object:
        """Release what the object holds (a socket, a file, a process); what it returns is the
        subclass's (``with`` drops it)."""

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
