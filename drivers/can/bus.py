"""python-can bus handling: open any interface, a single-owner endpoint, and waiting for a bus.

Nothing here knows the protocol: the endpoint moves :class:`can.Message` objects, drops the
owner's own frames (``udp_multicast`` loops every frame back to its sender, and refuses
``receive_own_messages=True``), and absorbs transmit back-pressure (ENOBUFS on socketcan) by
retrying briefly and then counting the drop, never by raising.
"""

from __future__ import annotations

import contextlib
import errno
import time
import weakref
from collections.abc import Callable, Iterable, Sequence
from typing import Any, Generic, NamedTuple, TypeVar

import can

from drivers.can import benchbus
from drivers.can.benchbus import BenchBus
from drivers.can.errors import BusError, FrameError
from drivers.can.message import FrameDecoder, decode_message, to_messages
from drivers.can.stats import LinkStats
from drivers.closing import Closing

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

_BACKPRESSURE_ERRNOS = frozenset({errno.ENOBUFS, errno.EAGAIN, errno.EWOULDBLOCK})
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
F = TypeVar("F")


class PolledFrames(NamedTuple, Generic[F]):
    """What one :meth:`CanEndpoint.poll_frames` call received.

    Attributes
    ----------
    frames
        The decoded frames, oldest first.
    rejected
        The error of each received frame that did not decode, oldest first.
    """

    frames: list[F]
    rejected: list[FrameError]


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


class CanEndpoint(Closing):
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
        self._bus: can.BusABC | None = bus
        self.own_ids = frozenset(own_ids)
        self.stats = stats if stats is not None else LinkStats()
        if label is None:
            label = _LABELS.get(bus) or f"{type(bus).__name__}:{bus.channel_info}"
        self.label = label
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

    @property
    def closed(self) -> bool:
        """True once :meth:`close` ran."""
        return self._bus is None

    @property
    def bus(self) -> can.BusABC:
        """The underlying python-can bus (for filters, notifiers, ...)."""
        return self._open_bus()

    def send(self, frames: Iterable[can.Message]) -> int:
        """Send ``frames`` in order; return how many went out.

        A full transmit buffer is retried for at most ``retry_budget`` seconds in all, then the
        frames that did not fit are dropped and counted in ``stats.send_dropped``; it never
        raises for that.

        Raises
        ------
        BusError
            When the bus is closed or fails otherwise (interface down, ...).
        """
        bus = self._open_bus()
        if isinstance(bus, BenchBus):
            return self._send_batches(bus.send_batch, list(frames))
        sent = 0
        deadline: float | None = None
        for msg in frames:
            while True:
                try:
                    bus.send(msg, timeout=self.send_timeout)
                    sent += 1
                    break
                except can.CanError as exc:
                    deadline = self._back_off(exc, deadline)
                    if deadline is None:
                        self.stats.send_dropped += 1
                        deadline = -1.0  # the budget is spent: no more retries in this call
                        break
        return sent

    def send_data(self, frames: Sequence[tuple[int, bytes]]) -> int:
        """Send standard (11-bit) data frames given as (id, payload) pairs; return how many
        went out.

        :meth:`send` of the same frames (same retries, drops and counters, same bytes on the
        wire), for the encoders' pairs (`CanProtocol.encode_commands
        <drivers.can.protocol.CanProtocol.encode_commands>`, ...). On the bench bus the
        pairs go into the datagram directly, with no ``can.Message`` each; other interfaces
        get a message per frame.

        Raises
        ------
        BusError
            When the bus is closed or fails otherwise (interface down, a frame no bus can
            carry, ...).
        """
        bus = self._open_bus()
        if isinstance(bus, BenchBus):
            return self._send_batches(bus.send_data, list(frames))
        return self.send(to_messages(frames))

    def _send_batches(self, send: Callable[[Sequence[T]], None], frames: list[T]) -> int:
        """The bench bus: ``frames`` in order, :data:`~drivers.can.benchbus.MAX_BATCH` frames
        per datagram (one datagram for a node's burst), with the same retry budget."""
        sent = 0
        deadline: float | None = None
        for start in range(0, len(frames), benchbus.MAX_BATCH):
            chunk = frames[start : start + benchbus.MAX_BATCH]
            while True:
                try:
                    send(chunk)
                    sent += len(chunk)
                    break
                except can.CanError as exc:
                    deadline = self._back_off(exc, deadline)
                    if deadline is None:
                        self.stats.send_dropped += len(chunk)
                        deadline = -1.0
                        break
        return sent

    def _back_off(self, exc: can.CanError, deadline: float | None) -> float | None:
        """After a failed send: wait a little and return the call's retry deadline, or None
        when its budget is spent (drop the frames); raise for a failure that is no back-pressure.
        """
        if not _is_backpressure(exc):
            raise self._error(f"send failed: {_describe(exc)}") from exc
        now = time.monotonic()
        if deadline is None:
            deadline = now + self.retry_budget
        if now >= deadline:
            return None
        self.stats.send_retries += 1
        time.sleep(min(2e-4, deadline - now))
        return deadline

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """Return the next frame that is not this node's own, or None after ``timeout`` [s].

        ``timeout=0`` polls; None blocks. The timeout bounds the whole call, however many own
        frames are dropped meanwhile.

        Raises
        ------
        BusError
            When the bus is closed or fails.
        """
        bus = self._open_bus()
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            remaining = None if deadline is None else max(0.0, deadline - time.monotonic())
            try:
                msg = bus.recv(remaining)
            except can.CanOperationError as exc:
                if UNDECODABLE_MARK not in str(exc):
                    raise self._error(f"receive failed: {_describe(exc)}") from exc
                self.stats.undecodable += 1  # one bad datagram on udp_multicast: skip it
                continue
            except can.CanError as exc:
                raise self._error(f"receive failed: {_describe(exc)}") from exc
            if msg is None:
                return None
            if self._is_own(msg):
                self.stats.own_dropped += 1
                continue
            return msg

    def drain(self, max_frames: int = 10_000) -> list[can.Message]:
        """Return the frames already waiting (not this node's own), without blocking.

        Parameters
        ----------
        max_frames
            Stop after this many, even if more wait (bounds the call under a flood).

        Returns
        -------
        list of can.Message
            Oldest first; empty when nothing waits.
        """
        out: list[can.Message] = []
        while len(out) < max_frames:
            msg = self.recv(0.0)
            if msg is None:
                break
            out.append(msg)
        return out

    def poll(self, timeout: float = 0.0, max_frames: int = 10_000) -> list[can.Message]:
        """Wait up to ``timeout`` [s] for a frame, then return it and every frame already waiting.

        The receive path of a loop that reads its sockets itself (no reader thread): wait on
        :meth:`fileno` with ``select``/``selectors`` together with the loop's other sockets, or
        call ``poll(0.0)`` once a cycle. Own frames are dropped and counted as in :meth:`recv`.

        Parameters
        ----------
        timeout
            Longest wait for the first frame [s]; 0 never blocks.
        max_frames
            Largest number of frames returned (see :meth:`drain`).

        Returns
        -------
        list of can.Message
            Oldest first; empty when none came within ``timeout``.

        Raises
        ------
        BusError
            When the bus is closed or fails.
        """
        first = self.recv(timeout)
        if first is None:
            return []
        return [first, *self.drain(max_frames - 1)] if max_frames > 1 else [first]

    def poll_frames(
        self, decoder: FrameDecoder[F], timeout: float = 0.0, max_frames: int = 10_000
    ) -> PolledFrames[F]:
        """:meth:`poll`, decoded: wait up to ``timeout`` [s], then decode every frame waiting.

        The batch receive path. On the bench bus (:mod:`drivers.can.benchbus`, no
        ``can_filters`` set) each datagram's records go straight to
        ``decoder.decode(arbitration_id, data)``, with no :class:`can.Message` per frame;
        own echoes are dropped by the datagram's header first, then frames with one of
        :attr:`own_ids` (another sender using our ids) as in :meth:`recv`. A record that is
        not a standard data frame (extended, remote, error) is refused from its message by
        :func:`~drivers.can.message.decode_message`. Any other interface takes the
        per-message path: :meth:`poll`, then ``decode_message`` of each. Both paths give the
        same frames, the
        same counters and the same errors.

        Parameters
        ----------
        decoder
            Decodes frames, e.g. a :class:`~drivers.can.protocol.CanProtocol` (which counts
            each outcome in its ``stats``).
        timeout
            Longest wait for the first frame [s]; 0 never blocks.
        max_frames
            Largest number of frames read in one call (bounds it under a flood); own frames
            dropped do not count.

        Returns
        -------
        PolledFrames
            ``frames``: the decoded frames, oldest first; ``rejected``: the `FrameError` of
            each frame that did not decode, oldest first (usually empty).

        Raises
        ------
        BusError
            When the bus is closed or fails.
        """
        bus = self._open_bus()
        frames: list[F] = []
        rejected: list[FrameError] = []
        if not isinstance(bus, BenchBus) or bus.filters:
            for msg in self.poll(timeout, max_frames):
                try:
                    frames.append(decode_message(decoder, msg))
                except FrameError as exc:
                    rejected.append(exc)
            return PolledFrames(frames, rejected)
        decode = decoder.decode
        own = self.own_ids
        stats = self.stats
        deadline = time.monotonic() + timeout
        wait = timeout
        left = max_frames
        while left > 0:
            try:
                records = bus.recv_records(wait, left)
            except can.CanError as exc:
                raise self._error(f"receive failed: {_describe(exc)}") from exc
            if not records:
                break
            for record in records:
                ident, flags = record[1], record[3]
                if flags == 0:
                    if ident in own:
                        stats.own_dropped += 1
                        continue
                    left -= 1
                    try:
                        frames.append(decode(ident, record[4]))
                    except FrameError as exc:
                        rejected.append(exc)
                    continue
                msg = benchbus.record_message(record, bus.group)
                if self._is_own(msg):
                    stats.own_dropped += 1
                    continue
                left -= 1
                try:
                    frames.append(decode_message(decoder, msg))
                except FrameError as exc:
                    rejected.append(exc)
            # as poll: wait until the timeout for a first frame that is not our own, then
            # take only what is already there
            wait = 0.0 if left < max_frames else max(0.0, deadline - time.monotonic())
        return PolledFrames(frames, rejected)

    @property
    def selectable(self) -> bool:
        """True when the bus has a file descriptor (:meth:`fileno`): socketcan, udp_multicast.

        python-can's in-process ``virtual`` bus has none: poll it with ``poll(0.0)``.
        """
        return self._fileno() >= 0

    def fileno(self) -> int:
        """The bus's file descriptor, readable when a frame (maybe an own one) is waiting.

        For ``select``, ``poll`` or ``selectors`` in a single-threaded loop; after it reports
        readable, :meth:`poll` with timeout 0 returns what came (possibly nothing, if only own
        frames or undecodable datagrams arrived). The descriptor stays the same while the
        endpoint is open.

        Raises
        ------
        BusError
            When the endpoint is closed, or the interface has no file descriptor (python-can's
            ``virtual`` bus; see :attr:`selectable`).
        """
        fd = self._fileno()
        if fd < 0:
            raise self._error("this interface has no file descriptor; call poll(0.0) instead")
        return fd

    def _fileno(self) -> int:
        try:
            return int(self._open_bus().fileno())
        except NotImplementedError:  # BusABC's default: the backend has no descriptor
            return -1

    def close(self) -> None:
        """Shut the bus down; idempotent."""
        bus, self._bus = self._bus, None
        if bus is not None:
            bus.shutdown()

    def _is_own(self, msg: can.Message) -> bool:
        return (
            not msg.is_extended_id and not msg.is_error_frame and msg.arbitration_id in self.own_ids
        )

    def _open_bus(self) -> can.BusABC:
        if self._bus is None:
            raise self._error("endpoint is closed")
        return self._bus

    def _error(self, reason: str) -> BusError:
        interface, _, channel = self.label.partition(":")
        return BusError(interface, channel, reason, retryable=False)


def _os_error(exc: BaseException) -> OSError | None:
    """The first OSError in ``exc``'s chain of causes (python-can wraps them)."""
    seen: BaseException | None = exc
    while seen is not None:
        if isinstance(seen, OSError):
            return seen
        seen = seen.__cause__ or seen.__context__
    return None


def _errno(exc: BaseException) -> int | None:
    code = getattr(exc, "error_code", None)  # can.CanError carries the errno for socketcan
    if isinstance(code, int):
        return code
    os_err = _os_error(exc)
    return os_err.errno if os_err is not None else None


def _is_backpressure(exc: can.CanError) -> bool:
    if isinstance(exc, can.CanTimeoutError):
        return True
    if _errno(exc) in _BACKPRESSURE_ERRNOS:
        return True
    # python-can's socketcan reports a socket that stayed unwritable with this text only.
    return "buffer full" in str(exc).lower()


#: What python-can's udp_multicast says of a datagram that is not a packed CAN message.
UNDECODABLE_MARK = "could not unpack"


def _describe(exc: BaseException) -> str:
    os_err = _os_error(exc)
    text = str(exc).strip() or type(exc).__name__
    if os_err is not None and os_err is not exc and os_err.strerror:
        text = f"{text} ({os_err.strerror.lower()})"
    return " ".join(text.split())


def _explain(interface: str, channel: str | None, exc: BaseException) -> tuple[str, bool]:
    """A one-line reason for an open failure, with a hint, and whether waiting may help."""
    if isinstance(exc, NotImplementedError | ImportError | TypeError | ValueError):
        return f"cannot use python-can interface {interface!r}: {_describe(exc)}", False
    code = _errno(exc)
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
        return f"permission denied: {_describe(exc)}", False
    return _describe(exc), code in _WAITABLE_ERRNOS
