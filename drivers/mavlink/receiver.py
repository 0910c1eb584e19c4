"""The controller's end of the IMU link: parses MAVLink 2, filters, converts to the model's angles.

`ImuReceiver.poll` reads what has arrived, parses HEARTBEAT, ATTITUDE and ATTITUDE_QUATERNION,
drops (and counts) what must not reach the controller, and returns `AttitudeSample` objects in
the model's coordinates (alpha, beta, gamma and their rates). Bad input never raises out of
`poll` and never keeps it beyond its timeout; only a lost link (TCP peer gone, serial device
unplugged) raises `MavlinkLinkError`, after which `open` / `try_open` reconnects.

A UDP datagram that holds exactly one good frame of those three is decoded by
`drivers.mavlink.fastcodec` (CRC and signature as pymavlink's, the signing timestamp rule of
`drivers.mavlink.signing`); anything else goes through pymavlink's parser, so odd input is
rejected and counted as it always was. Frames refused by signing are counted and summed up in
one log line per ``signing_log_interval_s`` at most, never one line per frame.
"""

from __future__ import annotations

import logging
import math
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from typing import Any, Literal, NamedTuple, Self

import numpy as np
from numpy.typing import NDArray

from drivers.closing import Closing
from drivers.mavlink import dialect
from drivers.mavlink.attitude import (
    MIN_COS_BETA,
    QUATERNION_NORM_TOLERANCE,
    model_state,
    ned_rotation,
    quaternion_rotation,
)
from drivers.mavlink.connection import (
    DEFAULT_BAUD,
    DEFAULT_CONNECT_TIMEOUT,
    CodecFile,
    Connection,
    Endpoint,
    parse_endpoint,
)
from drivers.mavlink.errors import FrameError, MavlinkConfigError, MavlinkLinkError
from drivers.mavlink.fastcodec import (
    LAYOUTS,
    MSG_ID_ATTITUDE,
    MSG_ID_HEARTBEAT,
    FastDecoder,
    message_values,
)
from drivers.mavlink.signing import DEFAULT_WINDOW_S, Verdict

log = logging.getLogger("drivers.mavlink.receiver")

SampleKind = Literal["attitude", "quaternion"]

#: Slack on the angle range checks [rad]: float32(pi) is 8.7e-8 above pi.
ANGLE_SLACK = 1e-6
#: Default largest accepted body rate [rad/s]: 2000 deg/s, a common gyro full scale.
DEFAULT_MAX_RATE = math.radians(2000.0)
#: Default shortest time between two log lines that sum up frames refused by signing [s].
DEFAULT_SIGNING_LOG_INTERVAL_S = 10.0

_SIX_DOUBLES = struct.Struct("6d")  # angles and rates, native float64 (numpy's default dtype)

Vector = NDArray[np.float64]


class AttitudeSample(NamedTuple):
    """One accepted attitude, in the model's coordinates (immutable).

    Attributes
    ----------
    time_boot_s
        The IMU's time since boot [s] (``time_boot_ms / 1000``).
    received_monotonic
        ``time.monotonic()`` when its bytes were read from the link [s].
    angles
        Platform angles (alpha, beta, gamma) (3,) [rad] (Rx Ry Rz, ENU world, FLU body).
    rates
        Their rates (alpha_dot, beta_dot, gamma_dot) (3,) [rad/s].
    kind
        ``"attitude"`` (ATTITUDE, Euler) or ``"quaternion"`` (ATTITUDE_QUATERNION).
    system, component
        MAVLink ids of the sender.
    repeats
        How many accepted samples of this kind and sender before this one carried exactly the
        same angles and rates (0 when they changed): a frozen sensor counts up.
    """

    time_boot_s: float
    received_monotonic: float
    angles: Vector
    rates: Vector
    kind: SampleKind
    system: int
    component: int
    repeats: int = 0


@dataclass(frozen=True)
class HeartbeatInfo:
    """The last accepted HEARTBEAT.

    Attributes
    ----------
    system, component
        Sender's ids.
    mav_type, autopilot, base_mode, custom_mode, system_status, mavlink_version
        The HEARTBEAT fields (MAV_TYPE, MAV_AUTOPILOT, MAV_MODE_FLAG bits, custom mode,
        MAV_STATE, MAVLink version).
    received_monotonic
        ``time.monotonic()`` when it was read [s].
    """

    system: int
    component: int
    mav_type: int
    autopilot: int
    base_mode: int
    custom_mode: int
    system_status: int
    mavlink_version: int
    received_monotonic: float


@dataclass
class ReceiverStats:
    """Named counters of an `ImuReceiver`; every byte or message lands in exactly one bucket.

    Attributes
    ----------
    bytes_received
        Bytes read from the link.
    messages
        Frames that parsed (CRC good), of any type, before filtering.
    bad_data
        Unparseable chunks: bad CRC, bad prefix/garbage, bad length, a frame cut off at the end
        of a UDP datagram (pymavlink's ``BAD_DATA``).
    bad_bytes
        Bytes in those chunks.
    ignored
        Good frames of other message types (or unknown ids).
    wrong_system, wrong_component
        Good frames from another system / component than expected.
    wrong_peer
        UDP datagrams from another address than ``peer`` (their frames are not parsed).
    unsigned, bad_signature
        With signing on: frames without a signature (MAVLink 1 included), and frames whose
        signature is wrong (a zero signature, another key, a corrupted frame).
    replayed
        With signing on: correctly signed frames whose signing timestamp is not newer than the
        newest of their stream (link id, system, component): a replay, or a reordered frame.
    outside_window
        With signing on: correctly signed frames of a stream new to this receiver whose
        timestamp is further than ``signing_window_s`` from this end's clock, behind (a
        replayed old capture, a sender clock behind) or ahead (a sender clock ahead).
    out_of_range
        ATTITUDE / ATTITUDE_QUATERNION with NaN or inf, an angle out of range, a rate above
        ``max_rate``, a non-unit quaternion, or at the Euler-rate singularity.
    stale
        Samples not newer than the newest accepted one of the same kind and sender (duplicate
        or reordered ``time_boot_ms``).
    clock_jumps
        Samples rejected because their ``time_boot_ms`` left the sender's clock: ahead of it by
        more than ``max_clock_step_s`` beyond the time elapsed on this end, or behind it by more
        than ``max_clock_jump_s`` (a reboot candidate not yet confirmed).
    clock_resets
        New clocks trusted: ``reboot_confirm_samples`` consecutive consistent samples on the
        new clock while the old one stayed silent (an IMU reboot).
    heartbeats, attitudes, quaternions
        Accepted HEARTBEAT, ATTITUDE, ATTITUDE_QUATERNION.
    heartbeats_sent
        HEARTBEATs this end handed to the OS.
    read_limit_hits
        Polls that stopped after ``max_reads_per_poll`` reads with data still waiting.
    opens, link_losses
        Successful opens; links lost while open (peer closed, device gone).
    peer_disconnects
        TCP clients that left a ``tcpin:`` receiver (it keeps listening for the next one).
    """

    bytes_received: int = 0
    messages: int = 0
    bad_data: int = 0
    bad_bytes: int = 0
    ignored: int = 0
    wrong_system: int = 0
    wrong_component: int = 0
    wrong_peer: int = 0
    unsigned: int = 0
    bad_signature: int = 0
    replayed: int = 0
    outside_window: int = 0
    out_of_range: int = 0
    stale: int = 0
    clock_jumps: int = 0
    clock_resets: int = 0
    heartbeats: int = 0
    attitudes: int = 0
    quaternions: int = 0
    heartbeats_sent: int = 0
    read_limit_hits: int = 0
    opens: int = 0
    link_losses: int = 0
    peer_disconnects: int = 0

    def as_dict(self) -> dict[str, int]:
        """The counters by name (for telemetry and logs)."""
        return {f.name: int(getattr(self, f.name)) for f in fields(self)}


@dataclass(frozen=True)
class ReceiverConfig:
    """Settings of an `ImuReceiver`, validated on construction.

    Attributes
    ----------
    endpoint
        mavutil connection string: ``udpin:127.0.0.1:14550`` behind mavlink-router,
        ``/dev/ttyUSB0`` for an IMU on a serial link, ``tcp:HOST:PORT``...
    baud
        Serial baud rate [bit/s] (e.g. 921600), unless the endpoint says ``DEVICE,BAUD``.
    expected_system
        Accept only this MAVLink system id; 0 accepts any.
    expected_component
        Accept only this component id; 0 accepts any (MAV_COMP_ID_IMU is 200).
    max_clock_jump_s
        A ``time_boot_ms`` this much older than the newest accepted is a reboot candidate [s];
        less is a reordered or duplicate sample (dropped as stale).
    max_clock_step_s
        Largest lead of ``time_boot_ms`` over the time elapsed on this end since the newest
        accepted sample [s]; a sample further ahead is rejected (a forward jump).
    reboot_confirm_samples
        Consecutive consistent samples on a new clock (after a jump) before it is trusted, with
        none on the old clock meanwhile.
    signing_key
        32-byte MAVLink 2 signing key: when set, only frames signed with it are accepted and
        this end signs its own; None accepts unsigned frames (and does not check signatures).
    signing_window_s
        With signing on: how far the timestamp of a stream this receiver has not seen yet may
        lie from its own wall clock, behind or ahead [s] (`drivers.mavlink.signing`).
    signing_log_interval_s
        With signing on: shortest time between two log lines that sum up refused frames [s].
    peer
        UDP: ``""`` (any), ``HOST`` or ``HOST:PORT`` of the only address datagrams are
        accepted from.
    quaternion_tolerance
        Largest accepted | |q| - 1 | of ATTITUDE_QUATERNION before normalizing.
    max_rate
        Largest accepted |p|, |q|, |r| [rad/s].
    min_cos_beta
        Smallest accepted |cos(beta)| (Euler-rate singularity at beta = +-pi/2).
    source_system, source_component
        This end's ids on its own HEARTBEATs.
    heartbeat_interval_s
        Period of this end's HEARTBEAT, sent from `poll` [s]; None sends none. A heartbeat
        also tells a ``udpout:`` peer (mavlink-router's server endpoints) where to send.
    max_reads_per_poll
        Reads after which `poll` returns even if more data waits (bounds its time under a
        flood).
    connect_timeout
        TCP client connect timeout [s].
    """

    endpoint: str
    baud: int = DEFAULT_BAUD
    expected_system: int = 1
    expected_component: int = 0
    max_clock_jump_s: float = 1.0
    max_clock_step_s: float = 0.1
    reboot_confirm_samples: int = 10
    signing_key: bytes | None = field(default=None, repr=False)
    signing_window_s: float = DEFAULT_WINDOW_S
    signing_log_interval_s: float = DEFAULT_SIGNING_LOG_INTERVAL_S
    peer: str = ""
    quaternion_tolerance: float = QUATERNION_NORM_TOLERANCE
    max_rate: float = DEFAULT_MAX_RATE
    min_cos_beta: float = MIN_COS_BETA
    source_system: int = 1
    source_component: int = dialect.MAV_COMP_ID_ONBOARD_COMPUTER
    heartbeat_interval_s: float | None = 1.0
    max_reads_per_poll: int = 256
    connect_timeout: float = DEFAULT_CONNECT_TIMEOUT
    parsed_endpoint: Endpoint = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "parsed_endpoint", parse_endpoint(self.endpoint, self.baud))
        for name, lo, hi in (("expected_system", 0, 255), ("expected_component", 0, 255)):
            value = getattr(self, name)
            if not (isinstance(value, int) and lo <= value <= hi):
                raise MavlinkConfigError(
                    f"mavlink.{name} must be an integer in {lo}..{hi}, got {value!r}"
                )
        for name in (
            "max_clock_jump_s",
            "max_clock_step_s",
            "quaternion_tolerance",
            "max_rate",
            "min_cos_beta",
            "connect_timeout",
            "signing_window_s",
            "signing_log_interval_s",
        ):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise MavlinkConfigError(f"mavlink.{name} must be a positive number, got {value!r}")
        hb = self.heartbeat_interval_s
        if hb is not None and not (isinstance(hb, int | float) and math.isfinite(hb) and hb > 0):
            raise MavlinkConfigError(
                f"mavlink.heartbeat_interval_s must be a positive number or None, got {hb!r}"
            )
        if not (isinstance(self.reboot_confirm_samples, int) and self.reboot_confirm_samples >= 1):
            raise MavlinkConfigError(
                f"mavlink.reboot_confirm_samples must be an integer >= 1, got "
                f"{self.reboot_confirm_samples!r}"
            )
        if self.signing_key is not None and len(self.signing_key) != dialect.SIGNING_KEY_LEN:
            raise MavlinkConfigError(
                f"mavlink signing key must have {dialect.SIGNING_KEY_LEN} bytes, "
                f"got {len(self.signing_key)}"
            )
        if not (isinstance(self.max_reads_per_poll, int) and self.max_reads_per_poll >= 1):
            raise MavlinkConfigError(
                f"mavlink.max_reads_per_poll must be an integer >= 1, got "
                f"{self.max_reads_per_poll!r}"
            )
        dialect.check_source_ids(self.source_system, self.source_component)


@dataclass
class _Clock:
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


@dataclass
class _Link:
    """What exists while the receiver is open: the bytes, the codec's file, the codec.

    ``fast`` decodes the plain datagrams (UDP with the fast path on), None otherwise.
    """

    connection: Connection
    file: CodecFile
    codec: Any
    fast: FastDecoder | None


class ImuReceiver(Closing):
    """Receives the IMU's attitude over MAVLink and hands it over in the model's coordinates.

    Parameters
    ----------
    config
        A `ReceiverConfig`, or just an endpoint string (defaults for the rest).
    clock
        Monotonic clock [s]; `time.monotonic` unless a test injects one.
    wall_clock
        Wall clock [s since the Unix epoch] that signing timestamps are compared with and
        this end's own follow; `time.time` unless a test injects one.
    fast_path
        Decode a UDP datagram that holds one good frame of the link's messages with
        `drivers.mavlink.fastcodec.FastDecoder` (the default), everything else with pymavlink's
        parser; False parses everything with pymavlink (the reference the tests and
        `benchmarks/mavlink_codec.py` compare it with). Samples and counters are the same.

    Notes
    -----
    Construction opens nothing: call `open` (raises) or `try_open` (returns False and keeps
    the one-line reason in `last_error`), or use the receiver as a context manager.
    """

    def __init__(
        self,
        config: ReceiverConfig | str,
        clock: Callable[[], float] = time.monotonic,
        *,
        wall_clock: Callable[[], float] = time.time,
        fast_path: bool = True,
    ) -> None:
        self.config = config if isinstance(config, ReceiverConfig) else ReceiverConfig(config)
        self.fast_path = fast_path
        self._wall_clock = wall_clock
        self.stats = ReceiverStats()
        self.last_heartbeat: HeartbeatInfo | None = None
        self.last_error: str | None = None
        self._clock = clock
        self._link: _Link | None = None
        # the trusted clock per sender (system, component) and kind
        self._clocks: dict[tuple[int, int], dict[SampleKind, _Clock]] = {}
        self._next_heartbeat = -math.inf
        self._peer_disconnects_before = 0  # from connections already closed
        self._bad_sigs_seen = 0
        # the refusals by signing last summed up in the log, and when
        self._refused_logged = (0, 0, 0, 0)
        self._refused_logged_at: float | None = None
        self._window_offset_s = 0.0  # of the newest frame refused as outside the window [s]
        self._refused_pending = False  # refusals not yet summed up in the log

    # ---- lifecycle ---------------------------------------------------------------------------
    @property
    def is_open(self) -> bool:
        """True while the link is open."""
        return self._link is not None

    @property
    def local_address(self) -> tuple[str, int] | None:
        """(host, port) of this end's socket while open (handy with ``udpin:...:0``)."""
        return None if self._link is None else self._link.connection.local_address

    def open(self) -> None:
        """Open the endpoint (a no-op when open).

        Raises
        ------
        MavlinkLinkError
            One line, e.g. ``cannot open MAVLink endpoint 'tcp:127.0.0.1:5760': [Errno 111]
            Connection refused``; the daemon logs it and calls `open` again later.
        """
        if self._link is not None:
            return
        cfg = self.config
        connection = Connection(
            cfg.parsed_endpoint,
            baud=cfg.baud,
            connect_timeout=cfg.connect_timeout,
            peer=cfg.peer,
        )
        file = CodecFile(connection)
        codec = dialect.new_codec(
            file,
            cfg.source_system,
            cfg.source_component,
            wall_clock=self._wall_clock,
            signing_window_s=cfg.signing_window_s,
        )
        if cfg.signing_key is not None:
            dialect.enable_signing(codec, cfg.signing_key)
        fast = FastDecoder(codec) if self.fast_path and connection.datagram else None
        self._link = _Link(connection, file, codec, fast)
        self._bad_sigs_seen = 0
        self._next_heartbeat = -math.inf
        self.last_error = None
        self.stats.opens += 1

    def try_open(self) -> bool:
        """`open`, but return False (reason in `last_error`) instead of raising a link error."""
        try:
            self.open()
        except MavlinkLinkError as exc:
            self.last_error = str(exc)
            return False
        return True

    def close(self) -> None:
        """Close the link (idempotent); counters and clock state are kept."""
        if self._link is not None:
            self._peer_disconnects_before += self._link.connection.peer_disconnects
            self._link.connection.close()
        self._link = None

    def __enter__(self) -> Self:
        self.open()
        return self

    # ---- sending -----------------------------------------------------------------------------
    def send_heartbeat(self) -> bool:
        """Send this end's HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER) now.

        Returns
        -------
        bool
            False when it was dropped (a ``udpin:`` end that no peer has spoken to yet).
        """
        link = self._require_open()
        sent_before = link.file.stats.sent
        link.codec.heartbeat_send(
            dialect.MAV_TYPE_ONBOARD_CONTROLLER,
            dialect.MAV_AUTOPILOT_INVALID,
            0,
            0,
            dialect.MAV_STATE_ACTIVE,
        )
        sent = link.file.stats.sent > sent_before
        self.stats.heartbeats_sent += int(sent)
        return sent

    # ---- receiving ---------------------------------------------------------------------------
    def fileno(self) -> int:
        """The link's file descriptor, readable when bytes wait: for a loop that ``select``s.

        A loop that reads its sockets itself (no reader thread) waits on it together with its
        other sockets and then calls ``poll()`` (timeout 0: never blocks). A ``tcpin:``
        server's descriptor changes when its client connects or leaves, and every `open`
        makes a new one: ask again after each `poll`.

        Raises
        ------
        MavlinkLinkError
            When the receiver is not open, or the link has no descriptor.
        """
        return self._require_open().connection.fileno()

    def poll(self, timeout: float = 0.0) -> list[AttitudeSample]:
        """Read what has arrived and return the accepted attitude samples, oldest first.

        Waits up to `timeout` [s] for the first accepted sample; once one is in, it drains
        what is already waiting and returns without waiting further. ``poll()`` (timeout 0)
        never blocks: it reads every pending datagram (at most ``max_reads_per_poll``) and
        returns the samples they carried, the newest last; it is the receive path of a loop
        without threads (see `fileno`), and the one the daemon's reader thread runs with a
        timeout.

        Returns
        -------
        list of AttitudeSample
            Possibly empty. HEARTBEATs update `last_heartbeat`; everything is counted in
            `stats`.

        Raises
        ------
        MavlinkLinkError
            Only when the link is not open or was lost (the receiver is then closed; `open`
            again). Bad input never raises.
        """
        link = self._require_open()
        connection = link.connection
        deadline = self._clock() + max(0.0, timeout)
        self._maybe_send_heartbeat()
        samples: list[AttitudeSample] = []
        reads = 0
        while True:
            try:
                data = connection.read()
            except MavlinkLinkError:
                self.stats.link_losses += 1
                self.close()
                raise
            if data:
                reads += 1
                self._feed(link, data, self._clock(), samples)
                if reads < self.config.max_reads_per_poll:
                    continue
                if connection.wait(0.0):
                    self.stats.read_limit_hits += 1
                break
            if samples:
                break
            remaining = deadline - self._clock()
            if remaining <= 0.0:
                break
            connection.wait(remaining)
        if not connection.datagram:  # only a tcpin: server has clients that leave
            self.stats.peer_disconnects = (
                self._peer_disconnects_before + connection.peer_disconnects
            )
        if self._refused_pending:
            self._log_refused()
        return samples

    # ---- internals ---------------------------------------------------------------------------
    def _require_open(self) -> _Link:
        if self._link is None:
            raise MavlinkLinkError(
                f"MAVLink endpoint {self.config.endpoint!r} is not open (call open())"
            )
        return self._link

    def _log_refused(self) -> None:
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
        self._refused_pending = False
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

    def _maybe_send_heartbeat(self) -> None:
        interval = self.config.heartbeat_interval_s
        if interval is None:
            return
        now = self._clock()
        if now >= self._next_heartbeat:
            self._next_heartbeat = now + interval
            try:
                self.send_heartbeat()
            except MavlinkLinkError:
                self.stats.link_losses += 1
                self.close()
                raise

    def _feed(self, link: _Link, data: bytes, received: float, out: list[AttitudeSample]) -> None:
        stats = self.stats
        stats.bytes_received += len(data)
        if not link.connection.source_allowed:
            stats.wrong_peer += 1
            return
        fast = link.fast
        if fast is not None:
            frame = fast.decode(data)
            if frame is not None:  # one good frame: nothing left for the parser
                stats.messages += 1
                msg_id, system, component, values = frame
                sample = self._accept(msg_id, system, component, values, received)
                if sample is not None:
                    out.append(sample)
                return
        codec = link.codec
        signing = codec.signing
        msg = codec.parse_char(data)
        while msg is not None:
            bad_sigs = signing.badsig_count
            mtype = msg.get_type()
            if mtype == "BAD_DATA":
                if msg.reason == dialect.SIGNATURE_REJECTED:
                    self._refused_pending = True
                    # pymavlink counts a refused signature block in badsig_count; the codec's
                    # check leaves why in last_verdict (None: the signature itself is wrong)
                    if signing.badsig_count <= self._bad_sigs_seen:
                        stats.unsigned += 1
                    elif signing.last_verdict is Verdict.REPLAYED:
                        stats.replayed += 1
                    elif signing.last_verdict in (Verdict.TOO_OLD, Verdict.TOO_NEW):
                        stats.outside_window += 1
                        self._window_offset_s = signing.last_offset_s
                    else:
                        stats.bad_signature += 1
                else:
                    stats.bad_data += 1
                    stats.bad_bytes += len(msg.data)
            else:
                stats.messages += 1
                msg_id = int(msg.get_msgId())
                if msg_id in LAYOUTS and mtype == LAYOUTS[msg_id].name:
                    sample = self._accept(
                        msg_id,
                        int(msg.get_srcSystem()),
                        int(msg.get_srcComponent()),
                        message_values(msg),
                        received,
                    )
                    if sample is not None:
                        out.append(sample)
                else:
                    stats.ignored += 1
            self._bad_sigs_seen = bad_sigs
            msg = codec.parse_char(b"")
        if link.connection.datagram:
            left = dialect.discard_partial(codec)
            if left:
                stats.bad_data += 1
                stats.bad_bytes += left

    def _accept(
        self,
        msg_id: int,
        system: int,
        component: int,
        values: tuple[Any, ...],
        received: float,
    ) -> AttitudeSample | None:
        """Filter and convert one good frame of `LAYOUTS` (fields in wire order)."""
        stats = self.stats
        cfg = self.config
        if cfg.expected_system and system != cfg.expected_system:
            stats.wrong_system += 1
            return None
        if cfg.expected_component and component != cfg.expected_component:
            stats.wrong_component += 1
            return None
        if msg_id == MSG_ID_HEARTBEAT:
            custom_mode, mav_type, autopilot, base_mode, system_status, version = values
            self.last_heartbeat = HeartbeatInfo(
                system,
                component,
                mav_type,
                autopilot,
                base_mode,
                custom_mode,
                system_status,
                version,
                received,
            )
            stats.heartbeats += 1
            return None
        kind: SampleKind = "attitude" if msg_id == MSG_ID_ATTITUDE else "quaternion"
        state = self._convert(values, kind)
        if state is None:
            stats.out_of_range += 1
            return None
        time_boot_ms = values[0]
        clock = self._fresh((system, component), kind, time_boot_ms, received)
        if clock is None:
            return None
        clock.repeats = clock.repeats + 1 if state == clock.values else 0
        clock.values = state
        if kind == "attitude":
            stats.attitudes += 1
        else:
            stats.quaternions += 1
        both = np.frombuffer(_SIX_DOUBLES.pack(*state))  # read-only: its buffer is bytes
        return AttitudeSample(
            time_boot_ms / 1000.0,
            received,
            both[:3],
            both[3:],
            kind,
            system,
            component,
            clock.repeats,
        )

    def _convert(
        self, values: tuple[Any, ...], kind: SampleKind
    ) -> tuple[float, float, float, float, float, float] | None:
        """(alpha, beta, gamma, their rates) of ATTITUDE / ATTITUDE_QUATERNION `values`."""
        cfg = self.config
        # comparisons are False for NaN: every range check below rejects NaN and inf
        limit = cfg.max_rate
        if kind == "attitude":
            _, roll, pitch, yaw, p, q, r = values
            if not (
                abs(p) <= limit
                and abs(q) <= limit
                and abs(r) <= limit
                and abs(roll) <= math.pi + ANGLE_SLACK
                and abs(pitch) <= math.pi / 2 + ANGLE_SLACK
                and abs(yaw) <= math.pi + ANGLE_SLACK
            ):
                return None
            try:
                return model_state(ned_rotation(roll, pitch, yaw), (p, q, r), cfg.min_cos_beta)
            except FrameError:
                return None
        _, w, x, y, z, p, q, r = values[:8]
        if not (abs(p) <= limit and abs(q) <= limit and abs(r) <= limit):
            return None  # the quaternion's finiteness is checked by the conversion
        try:
            R = quaternion_rotation(w, x, y, z, cfg.quaternion_tolerance)
            return model_state(R, (p, q, r), cfg.min_cos_beta)
        except FrameError:
            return None

    def _fresh(
        self, source: tuple[int, int], kind: SampleKind, time_boot_ms: int, received: float
    ) -> _Clock | None:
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
            clock = clocks[kind] = _Clock(time_boot_ms, received)
            return clock
        if self._continues(clock.boot_ms, clock.rx, time_boot_ms, received):
            clock.boot_ms, clock.rx, clock.candidate = time_boot_ms, received, None
            return clock
        cand = clock.candidate
        if cand is not None and self._continues(cand[0], cand[1], time_boot_ms, received):
            count = cand[2] + 1
            if count >= cfg.reboot_confirm_samples:
                self.stats.clock_resets += 1  # a new clock (IMU reboot): forget the old ones
                clocks.clear()
                clock = clocks[kind] = _Clock(time_boot_ms, received)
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

    def _continues(self, last_ms: int, last_rx: float, time_boot_ms: int, received: float) -> bool:
        """Newer than `last_ms` and ahead of it by at most the elapsed time + the step bound."""
        if time_boot_ms <= last_ms:
            return False
        lead = (time_boot_ms - last_ms) / 1000.0 - max(0.0, received - last_rx)
        return lead <= self.config.max_clock_step_s
