"""python-can bus handling: open any interface, a single-owner endpoint, and waiting for a bus.

Nothing here knows the protocol: the endpoint moves :class:`can.Message` objects, drops the
owner's own frames (``udp_multicast`` loops every frame back to its sender, and refuses
``receive_own_messages=True``), and absorbs transmit back-pressure (ENOBUFS on socketcan) by
retrying briefly and then counting the drop, never by raising. The endpoint is its sending
half (:mod:`drivers.can.sending`) and its receiving half (:mod:`drivers.can.receiving`) on one
owned bus (:mod:`drivers.can.owned_bus`).
"""

from __future__ import annotations

import contextlib
import errno
import time
import weakref
from collections.abc import Callable, Iterable
from typing import Any, TypeVar

import can

from drivers.can import benchbus
from drivers.can.benchbus import BenchBus
from drivers.can.causes import UNDECODABLE_MARK as UNDECODABLE_MARK
from drivers.can.causes import describe, errno_of
from drivers.can.errors import BusError
from drivers.can.message import FrameDecoder as FrameDecoder
from drivers.can.receiving import BusReceiver
from drivers.can.receiving import PolledFrames as PolledFrames
from drivers.can.sending import BusSender
from drivers.can.stats import LinkStats

#: The IPv4 group python-can's udp_multicast uses by default; works inside a private namespace.
UDP_MULTICAST_GROUP = "239.74.163.2"

#: Channel used when none is given, per interface.
DEFAULT_CHANNELS = {
    "socketcan": "vcan0",
    "udp_multicast": UDP_MULTICAST_GROUP,
    benchbus.INTERFACE: benchbus.DEFAULT_GROUP,
    "virtual": "hil",
}

#: Interfaces this package adds to python-can's list (opened by :func:`open_bus` directly).
EXTRA_INTERFACES = frozenset({benchbus.INTERFACE})

# python-can accepts `bitrate` on these interfaces but ignores it (BusABC swallows unknown
# keyword arguments): socketcan's bitrate belongs to the kernel (`ip link set can0 type can
# bitrate 1000000`), and the virtual buses have none. It is not passed to them, so that no one
# believes it was applied.
_NO_BITRATE = frozenset({"socketcan", "virtual", "udp_multicast", benchbus.INTERFACE})

_WAITABLE_ERRNOS = frozenset(
    {
        errno.ENODEV,
        errno.ENXIO,
        errno.ENOENT,
        errno.ENETDOWN,
        errno.ENETUNREACH,
        errno.EADDRNOTAVAIL,
        errno.EAFNOSUPPORT,
        errno.EAGAIN,
    }
)

T = TypeVar("T")


# ``interface:channel`` of the buses open_bus made, so that an endpoint's errors name them.
_LABELS: weakref.WeakKeyDictionary[can.BusABC, str] = weakref.WeakKeyDictionary()


def bus_label(interface: str, channel: str | None = None) -> str:
    """``interface:channel`` as used in messages, e.g. ``socketcan:vcan0``."""
    return f"{interface}:{channel if channel is not None else DEFAULT_CHANNELS.get(interface, '')}"


def open_bus(
    interface: str = "socketcan",
    channel: str | None = None,
    bitrate: int | None = 1_000_000,
    fd: bool = False,
    **options: Any,
) -> can.BusABC:
    """Open a python-can bus on any interface, configured only by these arguments.

    Parameters
    ----------
    interface
        A python-can interface name: ``socketcan`` (production: ``can0``; development:
        ``vcan0``), ``udp_multicast`` (cross-process virtual bus; channel = IPv4 group),
        ``bench`` (the desk's batching bus, :mod:`drivers.can.benchbus`; channel = IPv4
        group), ``virtual`` (in-process), or any other python-can backend.
    channel
        The interface's channel; None picks :data:`DEFAULT_CHANNELS` (``vcan0``,
        ``239.74.163.2``, ``hil``).
    bitrate
        Nominal bitrate [bit/s]. Passed to interfaces that configure it (pcan, kvaser, slcan,
        ...); not to socketcan (the kernel owns it: ``ip link set can0 type can bitrate
        1000000``) nor to the virtual buses, which have none.
    fd
        CAN FD; the protocol is classic CAN, so False (also for udp_multicast, whose own
        default is FD).
    **options
        Further keyword arguments for the backend, as python-can documents them.

    Returns
    -------
    can.BusABC
        The open bus; the caller owns it (close it, or hand it to a :class:`CanEndpoint`).

    Raises
    ------
    BusError
        One line naming ``interface:channel`` and the reason; ``retryable`` tells whether
        waiting may help (see :func:`wait_for_bus`).

    Notes
    -----
    python-can's configuration files and ``CAN_*`` environment variables are ignored
    (``ignore_config=True``): the service's own configuration is the only source.
    """
    chan = channel if channel is not None else DEFAULT_CHANNELS.get(interface)
    kwargs: dict[str, Any] = dict(options)
    if bitrate is not None and interface not in _NO_BITRATE:
        kwargs["bitrate"] = bitrate
    if interface == "virtual":
        kwargs.setdefault("protocol", can.CanProtocol.CAN_FD if fd else can.CanProtocol.CAN_20)
    else:
        kwargs["fd"] = fd
    try:
        if interface == benchbus.INTERFACE:
            bus: can.BusABC = BenchBus(channel=chan or benchbus.DEFAULT_GROUP, **kwargs)
        else:
            bus = can.Bus(channel=chan, interface=interface, ignore_config=True, **kwargs)
    except Exception as exc:  # python-can backends raise anything from OSError to ImportError
        reason, retryable = _explain(interface, chan, exc)
        raise BusError(interface, str(chan), reason, retryable=retryable) from exc
    with contextlib.suppress(TypeError):  # not weak-referenceable: a stand-in bus in a test
        _LABELS[bus] = bus_label(interface, chan)
    return bus


def wait_for_bus(
    opener: Callable[[], T],
    *,
    timeout: float | None = None,
    interval: float = 1.0,
    on_wait: Callable[[BusError], None] | None = None,
    sleep: Callable[[float], None] = time.sleep,
    clock: Callable[[], float] = time.monotonic,
) -> T:
    """Call ``opener`` until it stops raising a retryable :class:`BusError`.

    Parameters
    ----------
    opener
        Opens the bus or endpoint, e.g. ``lambda: open_bus("socketcan", "vcan0")``.
    timeout
        Give up after this long [s]; None waits for ever.
    interval
        Pause between tries [s].
    on_wait
        Called with each retryable error before the pause, e.g. to log
        ``f"waiting for {err}"`` -> "waiting for CAN bus socketcan:vcan0: no such device ...".
    sleep, clock
        Injected for tests.

    Returns
    -------
    The opener's result.

    Raises
    ------
    BusError
        At once for a non-retryable error; the last error, marked with the time waited,
        when ``timeout`` runs out.
    """
    start = clock()
    while True:
        try:
            return opener()
        except BusError as err:
            if not err.retryable:
                raise
            waited = clock() - start
            if timeout is not None and waited + interval > timeout:
                raise BusError(
                    err.interface,
                    err.channel,
                    f"{err.reason} (gave up after {waited:.1f} s)",
                    retryable=True,
                ) from err
            if on_wait is not None:
                on_wait(err)
            sleep(interval)


class CanEndpoint(BusSender, BusReceiver):
    """One node's access to a bus: sends bursts, receives with a timeout, drops its own frames.

    Like python-can's buses it has a single owner and is a context manager; closing it shuts
    the bus down.

    Parameters
    ----------
    bus
        An open python-can bus; the endpoint takes ownership.
    own_ids
        Standard (11-bit) ids this node transmits. Received frames with these ids are its own
        (udp_multicast loops them back) and are dropped and counted. Leave out ids that other
        nodes send too (ESTOP): their payload names the sender.
    stats
        Counters to update (``own_dropped``, ``send_retries``, ``send_dropped``).
    label
        ``interface:channel`` for messages; by default the one :func:`open_bus` gave the bus,
        else the bus's class and ``channel_info``.
    send_timeout
        How long one send may wait for room in the transmit queue [s].
    retry_budget
        Total time one :meth:`send` call may spend retrying a full transmit buffer [s];
        frames still not sent after it are dropped and counted.
    """

    def __init__(
        self,
        bus: can.BusABC,
        own_ids: Iterable[int] = (),
        *,
        stats: LinkStats | None = None,
        label: str | None = None,
        send_timeout: float = 0.001,
        retry_budget: float = 0.005,
    ) -> None:
        if label is None:
            label = _LABELS.get(bus) or f"{type(bus).__name__}:{bus.channel_info}"
        super().__init__(bus, own_ids, stats if stats is not None else LinkStats(), label)
        self.send_timeout = send_timeout
        self.retry_budget = retry_budget
        if isinstance(bus, BenchBus):
            bus.stats = self.stats  # it drops own echoes and junk itself, and counts them here

    @classmethod
    def open(
        cls,
        interface: str = "socketcan",
        channel: str | None = None,
        own_ids: Iterable[int] = (),
        *,
        stats: LinkStats | None = None,
        bitrate: int | None = 1_000_000,
        **options: Any,
    ) -> CanEndpoint:
        """Open a bus with :func:`open_bus` and wrap it; raises :class:`BusError`."""
        return cls(open_bus(interface, channel, bitrate=bitrate, **options), own_ids, stats=stats)


def _explain(interface: str, channel: str | None, exc: BaseException) -> tuple[str, bool]:
    """A one-line reason for an open failure, with a hint, and whether waiting may help."""
    if isinstance(exc, NotImplementedError | ImportError | TypeError | ValueError):
        return f"cannot use python-can interface {interface!r}: {describe(exc)}", False
    code = errno_of(exc)
    if code == errno.EAFNOSUPPORT and interface == "socketcan":
        return (
            "this kernel has no SocketCAN (AF_CAN not supported); load it with "
            "`modprobe can_raw vcan`, or use interface udp_multicast or virtual",
            True,
        )
    if code == errno.ENODEV and interface == "socketcan":
        return (
            f"no such CAN device {channel!r}; for a virtual one: `ip link add dev {channel} "
            f"type vcan && ip link set up {channel}`",
            True,
        )
    if code == errno.ENODEV and interface in ("udp_multicast", benchbus.INTERFACE):
        return (
            "no interface can carry the multicast group (no route); inside a private "
            "namespace: `ip link set lo up && ip route add 224.0.0.0/4 dev lo`",
            True,
        )
    if code == errno.ENETDOWN:
        return f"network interface {channel!r} is down (`ip link set up {channel}`)", True
    if code in (errno.EPERM, errno.EACCES):
        return f"permission denied: {describe(exc)}", False
    return describe(exc), code in _WAITABLE_ERRNOS
