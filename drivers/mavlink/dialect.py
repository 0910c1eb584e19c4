"""The one MAVLink wire format of the project: MAVLink 2 framing, pymavlink's ``common`` dialect.

The generated module ``pymavlink.dialects.v20.common`` is imported directly. pymavlink's
global dialect (``mavutil.mavlink``, chosen from the ``MAVLINK20`` / ``MAVLINK_DIALECT``
environment variables at import time and switched when a MAVLink 2 byte is first seen) is
never used: every codec here is built from this module, so the wire protocol is MAVLink 2
whatever was imported first and whatever the environment says. A MAVLink 2 parser also
accepts MAVLink 1 frames.
"""

from __future__ import annotations

import hashlib
import hmac
import time
from typing import Any

from pymavlink.dialects.v20 import common as _common

from drivers.mavlink.errors import MavlinkConfigError

#: The generated dialect module (messages, enums, the MAVLink codec class).
mavlink: Any = _common
#: Name of the dialect (``common``: HEARTBEAT, ATTITUDE, ATTITUDE_QUATERNION are in it).
DIALECT_NAME: str = str(_common.DIALECT)
#: The framing version every codec here emits.
WIRE_PROTOCOL_VERSION: str = str(_common.WIRE_PROTOCOL_VERSION)

MAV_COMP_ID_IMU: int = int(_common.MAV_COMP_ID_IMU)  # 200
MAV_COMP_ID_ONBOARD_COMPUTER: int = int(_common.MAV_COMP_ID_ONBOARD_COMPUTER)  # 191
MAV_TYPE_GENERIC: int = int(_common.MAV_TYPE_GENERIC)  # 0
MAV_TYPE_ONBOARD_CONTROLLER: int = int(_common.MAV_TYPE_ONBOARD_CONTROLLER)  # 18
MAV_AUTOPILOT_INVALID: int = int(_common.MAV_AUTOPILOT_INVALID)  # 8
MAV_STATE_ACTIVE: int = int(_common.MAV_STATE_ACTIVE)  # 4


def check_source_ids(system: int, component: int) -> None:
    """Raise `MavlinkConfigError` unless system is in 1..255 and component in 0..255."""
    if not (
        isinstance(system, int)
        and isinstance(component, int)
        and 1 <= system <= 255
        and 0 <= component <= 255
    ):
        raise MavlinkConfigError(
            f"MAVLink source ids must be system 1..255, component 0..255, got "
            f"({system!r}, {component!r})"
        )


#: Length of a MAVLink 2 signing key [bytes] (SHA-256 secret).
SIGNING_KEY_LEN = 32
#: 2015-01-01T00:00:00Z, the epoch of MAVLink 2 signing timestamps [s since the Unix epoch].
SIGNING_EPOCH_UNIX_S = 1420070400
#: BAD_DATA reason pymavlink gives a frame whose signature is missing or wrong.
SIGNATURE_REJECTED = "Invalid signature"


def signing_timestamp(unix_time_s: float | None = None) -> int:
    """MAVLink 2 signing timestamp: 10 us units since 2015-01-01 UTC (the spec's clock)."""
    now = time.time() if unix_time_s is None else unix_time_s
    return max(0, int((now - SIGNING_EPOCH_UNIX_S) * 100_000))


class _Codec(_common.MAVLink):  # type: ignore[misc]
    """pymavlink's codec with the signature checked before the stream's timestamp is advanced.

    pymavlink 2.4 records a frame's signing timestamp before it compares the signature, so one
    forged frame with a bad signature and a timestamp far in the future made every later good
    frame of that stream "old" and rejected. Here a frame must carry a good signature first.
    """

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        key = self.signing.secret_key
        assert key is not None
        digest = hashlib.sha256(bytes(key) + bytes(msgbuf[:-6])).digest()[:6]
        if not hmac.compare_digest(digest, bytes(msgbuf[-6:])):
            return False
        return bool(super().check_signature(msgbuf, srcSystem, srcComponent))


def enable_signing(codec: Any, key: bytes, link_id: int = 0) -> None:
    """Sign every frame `codec` sends and reject unsigned or badly signed frames it parses.

    Parameters
    ----------
    codec
        A codec from `new_codec`.
    key
        The 32-byte secret shared by both ends.
    link_id
        MAVLink 2 link id stamped on outgoing signatures (0..255).

    Raises
    ------
    MavlinkConfigError
        A key of another length.
    """
    if len(key) != SIGNING_KEY_LEN:
        raise MavlinkConfigError(
            f"a MAVLink signing key has {SIGNING_KEY_LEN} bytes, this one has {len(key)}"
        )
    codec.signing.secret_key = bytes(key)
    codec.signing.sign_outgoing = True
    codec.signing.link_id = int(link_id)
    codec.signing.timestamp = signing_timestamp()
    codec.signing.allow_unsigned_callback = None


def new_codec(file: Any, source_system: int, source_component: int) -> Any:
    """A MAVLink 2 codec (``common`` dialect) that writes to `file` and parses robustly.

    Parameters
    ----------
    file
        Object with a ``write(bytes)`` method, used by the ``*_send`` methods; may be None
        for a codec that only parses.
    source_system, source_component
        System and component id stamped on every message sent (1..255, 0..255).

    Returns
    -------
    pymavlink.dialects.v20.common.MAVLink
        Parser/encoder; with ``robust_parsing`` on, bad bytes come back as ``BAD_DATA``
        messages instead of exceptions.

    Raises
    ------
    MavlinkConfigError
        Ids out of range.
    """
    check_source_ids(source_system, source_component)
    codec = _Codec(file, srcSystem=source_system, srcComponent=source_component)
    codec.robust_parsing = True
    return codec


def discard_partial(codec: Any) -> int:
    """Drop a partial frame left in a parser's buffer; return how many bytes were dropped.

    Used at the end of each UDP datagram: MAVLink frames never span datagrams, so bytes left
    over are a truncated or corrupted frame, and keeping them would swallow the start of the
    next, good datagram. Touches the generated parser's buffer fields (``buf``,
    ``buf_index``, ``expected_length``), as in pymavlink 2.4.x.
    """
    left = int(codec.buf_len())
    if left:
        codec.buf = bytearray()
        codec.buf_index = 0
        codec.expected_length = _common.HEADER_LEN_V1 + 2
    return left
