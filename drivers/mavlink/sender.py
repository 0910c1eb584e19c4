"""The IMU end of the link: encodes the platform's attitude as MAVLink 2 and sends it.

Used by the virtual plant that emulates the IMU (and by tests and benchmarks). Attitudes are
given in the model's frames (ENU world, FLU body) and converted by `drivers.mavlink.attitude`;
the ``send_raw_*`` methods put NED/FRD values on the wire exactly as given, for fault
injection (NaN, out-of-range angles, non-unit quaternions). Frames are packed by
`drivers.mavlink.fastcodec.FastEncoder`, byte for byte as pymavlink packs them.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike

from drivers.closing import Closing
from drivers.mavlink import dialect
from drivers.mavlink.attitude import (
    EulerAttitude,
    QuaternionAttitude,
    Rot9,
    Vec3,
    as_rot9,
    as_vec3,
    check_rotation,
    model_rotation,
    ned_euler,
    quaternion,
    swap_frames,
    swap_rates,
)
from drivers.mavlink.connection import (
    DEFAULT_BAUD,
    DEFAULT_CONNECT_TIMEOUT,
    CodecFile,
    Connection,
    WriteStats,
)
from drivers.mavlink.errors import MavlinkConfigError
from drivers.mavlink.fastcodec import FastEncoder

#: time_boot_ms is a uint32 on the wire: it wraps after about 49.7 days.
TIME_BOOT_MS_MODULUS = 2**32


#: What an `ImuSender` has put on the link (sent, dropped, bytes_sent).
SenderStats = WriteStats


def _time_boot_ms(time_boot_ms: int) -> int:
    t = int(time_boot_ms)
    if t < 0:
        raise MavlinkConfigError(f"time_boot_ms must be >= 0, got {time_boot_ms!r}")
    return t % TIME_BOOT_MS_MODULUS


def _ned_frd(attitude: ArrayLike, omega_flu: ArrayLike) -> tuple[Rot9, Vec3]:
    """R_ned_frd (9,) row by row and (p, q, r) of an attitude in the model's frames."""
    a = np.asarray(attitude, dtype=np.float64)
    if a.shape == (3,):  # the platform angles: their rotation
        R: Rot9 = model_rotation(*a.tolist())
    elif a.shape == (3, 3):
        R = check_rotation(as_rot9(a, "R_enu_flu"), "R_enu_flu")
    else:
        raise MavlinkConfigError(
            f"attitude must be R_enu_flu (3, 3) or (alpha, beta, gamma) (3,), got shape {a.shape}"
        )
    return swap_frames(R), swap_rates(as_vec3(omega_flu, "omega_flu"))


class ImuSender(Closing):
    """Sends HEARTBEAT, ATTITUDE and ATTITUDE_QUATERNION as an IMU would.

    Opens the endpoint on construction; use as a context manager or call `close`.

    Parameters
    ----------
    endpoint
        mavutil connection string, e.g. ``udpout:127.0.0.1:14550`` (see
        `drivers.mavlink.connection`).
    source_system, source_component
        Ids stamped on every message; 1 and MAV_COMP_ID_IMU (200) by default.
    mav_type
        HEARTBEAT ``type`` (MAV_TYPE); MAV_TYPE_GENERIC by default (MAVLink has no IMU type).
    baud
        Serial baud rate [bit/s] when the endpoint is a serial device.
    connect_timeout
        TCP client connect timeout [s].
    signing_key
        32-byte MAVLink 2 signing key: every frame is signed with it (the receiver's key must
        be the same); None sends unsigned frames. Each frame's signing timestamp is
        max(previous + 1, now) of `wall_clock`, on either path (`drivers.mavlink.signing`), so
        a receiver started at any time accepts the stream at once.
    wall_clock
        Wall clock [s since the Unix epoch] the signing timestamps follow; `time.time` unless
        a test injects one.
    fast_path
        Pack frames with `drivers.mavlink.fastcodec.FastEncoder` (the default; byte for byte
        pymavlink's frames) or, False, with pymavlink's message objects (the reference the
        tests and `benchmarks/mavlink_codec.py` compare it with).

    Raises
    ------
    MavlinkConfigError, MavlinkLinkError
        See `drivers.mavlink.connection.Connection`.
    """

    def __init__(
        self,
        endpoint: str,
        *,
        source_system: int = 1,
        source_component: int = dialect.MAV_COMP_ID_IMU,
        mav_type: int = dialect.MAV_TYPE_GENERIC,
        baud: int = DEFAULT_BAUD,
        connect_timeout: float = DEFAULT_CONNECT_TIMEOUT,
        signing_key: bytes | None = None,
        wall_clock: Callable[[], float] = time.time,
        fast_path: bool = True,
    ) -> None:
        self.source_system = source_system
        self.source_component = source_component
        self.mav_type = mav_type
        dialect.check_source_ids(source_system, source_component)  # before opening anything
        self._connection = Connection(endpoint, baud=baud, connect_timeout=connect_timeout)
        self._file = CodecFile(self._connection)
        self._codec = dialect.new_codec(
            self._file, source_system, source_component, wall_clock=wall_clock
        )
        if signing_key is not None:
            dialect.enable_signing(self._codec, signing_key)
        self._encoder = FastEncoder(self._codec) if fast_path else None
        #: Messages sent and dropped, bytes sent.
        self.stats: SenderStats = self._file.stats

    # ---- properties --------------------------------------------------------------------------
    @property
    def endpoint(self) -> str:
        """The connection string."""
        return self._connection.endpoint.text

    @property
    def local_address(self) -> tuple[str, int] | None:
        """(host, port) of this end's socket; None for serial."""
        return self._connection.local_address

    @property
    def closed(self) -> bool:
        """True once `close` was called."""
        return self._connection.closed

    # ---- sending -----------------------------------------------------------------------------
    def service(self, max_reads: int = 16) -> int:
        """Read and discard what peers sent (their heartbeats); return the bytes discarded.

        Reading is what lets a ``udpin:`` sender learn whom to send to and keeps socket buffers
        from filling; every ``send_*`` method calls it first.
        """
        total = 0
        for _ in range(max_reads):
            data = self._connection.read()
            if not data:
                break
            total += len(data)
        return total

    def send_heartbeat(self, system_status: int = dialect.MAV_STATE_ACTIVE) -> None:
        """Send a HEARTBEAT (type `mav_type`, autopilot MAV_AUTOPILOT_INVALID)."""
        self.service()
        if self._encoder is None:
            self._codec.heartbeat_send(
                self.mav_type, dialect.MAV_AUTOPILOT_INVALID, 0, 0, system_status
            )
            return
        self._write(
            self._encoder.heartbeat(
                self.mav_type, dialect.MAV_AUTOPILOT_INVALID, 0, 0, system_status
            )
        )

    def _write(self, frame: bytes) -> None:
        """Hand a frame of the fast encoder to the link, as pymavlink's ``send`` would."""
        assert self._encoder is not None
        self._file.write(frame)
        self._encoder.sent(frame)

    def send_attitude(self, time_boot_ms: int, attitude: ArrayLike, omega_flu: ArrayLike) -> None:
        """Send ATTITUDE for the platform's attitude in the model's frames.

        Parameters
        ----------
        time_boot_ms
            IMU time since boot [ms], >= 0 (wraps modulo 2**32 on the wire).
        attitude
            Either R_enu_flu (3, 3) (FLU body -> ENU world, e.g. MuJoCo's ``xmat``) or the
            platform angles (alpha, beta, gamma) (3,) [rad].
        omega_flu
            Platform angular velocity in its FLU body frame (3,) [rad/s].

        Raises
        ------
        FrameError
            Non-finite values, or a matrix that is not a proper rotation.
        MavlinkConfigError
            A negative `time_boot_ms` or an `attitude` of another shape.
        MavlinkLinkError
            The link is closed or lost (TCP peer gone).
        """
        rotation, (p, q, r) = _ned_frd(attitude, omega_flu)
        self.send_raw_attitude(time_boot_ms, EulerAttitude(*ned_euler(rotation), p, q, r))

    def send_attitude_quaternion(
        self, time_boot_ms: int, attitude: ArrayLike, omega_flu: ArrayLike
    ) -> None:
        """Send ATTITUDE_QUATERNION; arguments as in `send_attitude`."""
        rotation, (p, q, r) = _ned_frd(attitude, omega_flu)
        att = QuaternionAttitude(*quaternion(rotation), p, q, r)
        t = _time_boot_ms(time_boot_ms)
        self.service()
        if self._encoder is None:
            self._codec.attitude_quaternion_send(t, *att)
        else:
            self._write(self._encoder.attitude_quaternion(t, att))

    def send_raw_attitude(self, time_boot_ms: int, att: EulerAttitude) -> None:
        """Send ATTITUDE with NED/FRD values exactly as given (no checks; fault injection).

        Parameters
        ----------
        time_boot_ms
            [ms], >= 0.
        att
            ZYX Euler angles of R_ned_frd [rad] and FRD body rates [rad/s].
        """
        t = _time_boot_ms(time_boot_ms)
        values = EulerAttitude(*map(float, att))
        self.service()
        if self._encoder is None:
            self._codec.attitude_send(t, *values)
        else:
            self._write(self._encoder.attitude(t, values))

    def send_raw_attitude_quaternion(
        self, time_boot_ms: int, q_wxyz: ArrayLike, p: float, q: float, r: float
    ) -> None:
        """Send ATTITUDE_QUATERNION with values as given (no normalization; fault injection).

        Parameters
        ----------
        time_boot_ms
            [ms], >= 0.
        q_wxyz
            Quaternion of R_ned_frd (4,), order (w, x, y, z).
        p, q, r
            FRD body rates [rad/s].

        Notes
        -----
        ``repr_offset_q`` (a MAVLink 2 extension for display only) is sent as (0, 0, 0, 0):
        "not supported".
        """
        t = _time_boot_ms(time_boot_ms)
        w, x, y, z = np.asarray(q_wxyz, dtype=np.float64).reshape(4).tolist()
        att = QuaternionAttitude(w, x, y, z, float(p), float(q), float(r))
        self.service()
        if self._encoder is None:
            self._codec.attitude_quaternion_send(t, *att)
        else:
            self._write(self._encoder.attitude_quaternion(t, att))

    # ---- lifecycle ---------------------------------------------------------------------------
    def close(self) -> None:
        """Close the link (idempotent)."""
        self._connection.close()
