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
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import common as _common

from drivers.mavlink.errors import MavlinkConfigError
from drivers.mavlink.signing import (
    DEFAULT_WINDOW_S,
    SigningState,
)
from drivers.mavlink.signing import SIGNING_EPOCH_UNIX_S as SIGNING_EPOCH_UNIX_S
from drivers.mavlink.signing import signing_timestamp as signing_timestamp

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
#: BAD_DATA reason pymavlink gives a frame whose signature is missing or wrong.
SIGNATURE_REJECTED = "Invalid signature"


class _Codec(_common.MAVLink):  # type: ignore[misc]
    """pymavlink's codec with `SigningState` and its own check of a signed frame.

    pymavlink 2.4 records a frame's signing timestamp before it compares the signature, so one
    forged frame with a bad signature and a timestamp far in the future made every later good
    frame of that stream "old" and rejected; it also logs one INFO line per refused frame (a
    flood of replays is a flood of log lines) and accepts a new stream up to a minute old.
    Here the signature is compared first, the timestamp rule is `SigningState.admit` (the
    one the fast decoder asks too), and nothing is logged per frame: the receiver counts
    refusals and logs a summary at a bounded rate.
    """

    def __init__(self, file: Any, srcSystem: int, srcComponent: int, signing: SigningState) -> None:
        super().__init__(file, srcSystem=srcSystem, srcComponent=srcComponent)
        self.signing = signing

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        signing = self.signing
        key = signing.secret_key
        assert key is not None
        digest = hashlib.sha256(bytes(key) + bytes(msgbuf[:-6])).digest()[:6]
        if not hmac.compare_digest(digest, bytes(msgbuf[-6:])):
            signing.last_verdict = None
            return False
        timestamp = int.from_bytes(msgbuf[-12:-6], "little")
        stream = (int(msgbuf[-13]), int(srcSystem), int(srcComponent))
        return bool(signing.admit(stream, timestamp))


def enable_signing(codec: Any, key: bytes, link_id: int = 0) -> None:
    """Sign every frame `codec` sends and reject unsigned or badly signed frames it parses.

    Parameters
    ----------
    codec
        A codec from `new_codec` (its ``signing`` is a `SigningState`: the timestamp follows
        the clock, a new stream must lie within the window).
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
    codec.signing.allow_unsigned_callback = None


def new_codec(
    file: Any,
    source_system: int,
    source_component: int,
    *,
    wall_clock: Callable[[], float] = time.time,
    signing_window_s: float = DEFAULT_WINDOW_S,
) -> Any:
    """A MAVLink 2 codec (``common`` dialect) that writes to `file` and parses robustly.

    Parameters
    ----------
    file
        Object with a ``write(bytes)`` method, used by the ``*_send`` methods; may be None
        for a codec that only parses.
    source_system, source_component
        System and component id stamped on every message sent (1..255, 0..255).
    wall_clock
        The clock its signing timestamps follow [s since the Unix epoch].
    signing_window_s
        How far a new signed stream's timestamp may lie from `wall_clock`, either way [s]
        (`drivers.mavlink.signing`); used once `enable_signing` is called.

    Returns
    -------
    pymavlink.dialects.v20.common.MAVLink
        Parser/encoder; with ``robust_parsing`` on, bad bytes come back as ``BAD_DATA``
        messages instead of exceptions.

    Raises
    ------
    MavlinkConfigError
        Ids out of range, or a window that is not a positive number.
    """
    check_source_ids(source_system, source_component)
    try:
        signing = SigningState(wall_clock, signing_window_s)
    except ValueError as exc:
        raise MavlinkConfigError(str(exc)) from None
    codec = _Codec(file, source_system, source_component, signing)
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
