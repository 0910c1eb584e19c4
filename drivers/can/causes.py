"""Reading python-can's exceptions: the errno behind them, back-pressure, one-line reasons."""

from __future__ import annotations

import errno

import can

#: What python-can's udp_multicast says of a datagram that is not a packed CAN message.
UNDECODABLE_MARK = "could not unpack"

_BACKPRESSURE_ERRNOS = frozenset({errno.ENOBUFS, errno.EAGAIN, errno.EWOULDBLOCK})


def os_error(exc: BaseException) -> OSError | None:
    """The first OSError in ``exc``'s chain of causes (python-can wraps them)."""
    seen: BaseException | None = exc
    while seen is not None:
        if isinstance(seen, OSError):
            return seen
        seen = seen.__cause__ or seen.__context__
    return None


def errno_of(exc: BaseException) -> int | None:
    """The errno behind ``exc``, or None when it has none."""
    code = getattr(exc, "error_code", None)  # can.CanError carries the errno for socketcan
    if isinstance(code, int):
        return code
    os_err = os_error(exc)
    return os_err.errno if os_err is not None else None


def is_backpressure(exc: can.CanError) -> bool:
    """True when a send failed only because the transmit buffer is full (retry later)."""
    if isinstance(exc, can.CanTimeoutError):
        return True
    if errno_of(exc) in _BACKPRESSURE_ERRNOS:
        return True
    # python-can's socketcan reports a socket that stayed unwritable with this text only.
    return "buffer full" in str(exc).lower()


def describe(exc: BaseException) -> str:
    """``exc`` in one line, with the OS's words for the errno behind it."""
    os_err = os_error(exc)
    text = str(exc).strip() or type(exc).__name__
    if os_err is not None and os_err is not exc and os_err.strerror:
        text = f"{text} ({os_err.strerror.lower()})"
    return " ".join(text.split())
