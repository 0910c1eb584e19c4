"""What the CiA 402 master and the emulated drives share: objects, words, the EDS and units.

The object dictionary has one source, the EDS file (``config/cia402/pendulum-drive.eds`` or
a vendor's with the same objects); `load_eds` reads it with the ``canopen`` package and
refuses, in one line, a file that lacks an object the loop needs or gives it another type.
`DriveScaling` turns the drive's integers into SI units by the drive's own factors (encoder
resolution 0x608F, feed constant 0x6092, rated torque 0x6076); `PdoLayout` packs and unpacks
one PDO's mapped objects with one precompiled ``struct`` format, so that the period's PDOs
cost no per-object dictionary look-up.
"""

from __future__ import annotations

import enum
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import canopen
from canopen import objectdictionary as odmod

#: The project's EDS for its CiA 402 torque drives.
EDS_PATH = Path(__file__).resolve().parents[2] / "config" / "cia402" / "pendulum-drive.eds"

# Communication objects (CiA 301) and COB-ID bases.
DEVICE_TYPE = 0x1000
ERROR_REGISTER = 0x1001
CONSUMER_HEARTBEAT = 0x1016
PRODUCER_HEARTBEAT = 0x1017
RPDO1_COMM, RPDO1_MAP = 0x1400, 0x1600
TPDO1_COMM, TPDO1_MAP = 0x1800, 0x1A00
TPDO2_COMM, TPDO2_MAP = 0x1801, 0x1A01
SYNC_ID = 0x080
EMCY_BASE = 0x080
TPDO1_BASE, TPDO2_BASE = 0x180, 0x280
RPDO1_BASE = 0x200
SDO_TX_BASE, SDO_RX_BASE = 0x580, 0x600
HEARTBEAT_BASE = 0x700
NMT_ID = 0x000

# Drive profile objects (CiA 402).
ABORT_CONNECTION = 0x6007
ERROR_CODE = 0x603F
CONTROLWORD = 0x6040
STATUSWORD = 0x6041
QUICK_STOP_OPTION = 0x605A
MODES_OF_OPERATION = 0x6060
MODES_DISPLAY = 0x6061
POSITION_ACTUAL = 0x6064
VELOCITY_ACTUAL = 0x606C
TARGET_TORQUE = 0x6071
MAX_TORQUE = 0x6072
RATED_TORQUE = 0x6076
TORQUE_ACTUAL = 0x6077
ENCODER_RESOLUTION = 0x608F
FEED_CONSTANT = 0x6092
SUPPORTED_MODES = 0x6502

#: 0x1000's low 16 bits: the device profile number.
PROFILE_402 = 402
#: 0x6060: cyclic synchronous torque.
MODE_CST = 10
#: 0x605A: quick stop ramp, then Switch On Disabled (torque off, the holding brake applied).
QUICK_STOP_THEN_DISABLED = 2
#: 0x6502 bit of cyclic synchronous torque.
SUPPORTS_CST = 1 << 9

#: The NMT state bytes of a heartbeat (CiA 301).
NMT_BOOTUP, NMT_STOPPED, NMT_OPERATIONAL, NMT_PRE_OPERATIONAL = 0x00, 0x04, 0x05, 0x7F
#: NMT command specifiers.
NMT_START, NMT_STOP, NMT_ENTER_PRE_OP, NMT_RESET_NODE, NMT_RESET_COMM = 0x01, 0x02, 0x80, 0x81, 0x82

#: Objects the loop maps or reads, with the data types it needs (canopen's type codes).
REQUIRED: dict[tuple[int, int], int] = {
    (DEVICE_TYPE, 0): odmod.UNSIGNED32,
    (PRODUCER_HEARTBEAT, 0): odmod.UNSIGNED16,
    (CONSUMER_HEARTBEAT, 1): odmod.UNSIGNED32,
    (RPDO1_COMM, 1): odmod.UNSIGNED32,
    (RPDO1_MAP, 1): odmod.UNSIGNED32,
    (TPDO1_COMM, 1): odmod.UNSIGNED32,
    (TPDO1_MAP, 1): odmod.UNSIGNED32,
    (TPDO2_COMM, 1): odmod.UNSIGNED32,
    (TPDO2_MAP, 1): odmod.UNSIGNED32,
    (CONTROLWORD, 0): odmod.UNSIGNED16,
    (STATUSWORD, 0): odmod.UNSIGNED16,
    (QUICK_STOP_OPTION, 0): odmod.INTEGER16,
    (MODES_OF_OPERATION, 0): odmod.INTEGER8,
    (POSITION_ACTUAL, 0): odmod.INTEGER32,
    (VELOCITY_ACTUAL, 0): odmod.INTEGER32,
    (TARGET_TORQUE, 0): odmod.INTEGER16,
    (RATED_TORQUE, 0): odmod.UNSIGNED32,
    (TORQUE_ACTUAL, 0): odmod.INTEGER16,
    (ENCODER_RESOLUTION, 1): odmod.UNSIGNED32,
    (ENCODER_RESOLUTION, 2): odmod.UNSIGNED32,
    (FEED_CONSTANT, 1): odmod.UNSIGNED32,
    (FEED_CONSTANT, 2): odmod.UNSIGNED32,
}

#: The loop's PDO mapping: (index, subindex, bits) per mapped object, in order.
RPDO1_MAPPING = ((CONTROLWORD, 0, 16), (TARGET_TORQUE, 0, 16))
TPDO1_MAPPING = ((STATUSWORD, 0, 16), (TORQUE_ACTUAL, 0, 16), (POSITION_ACTUAL, 0, 32))
TPDO2_MAPPING = ((VELOCITY_ACTUAL, 0, 32),)

_TYPE_CODES = {
    odmod.INTEGER8: "b",
    odmod.INTEGER16: "h",
    odmod.INTEGER32: "i",
    odmod.UNSIGNED8: "B",
    odmod.UNSIGNED16: "H",
    odmod.UNSIGNED32: "I",
}


class EdsError(ValueError):
    """An EDS file that cannot serve the loop (one line: the file and what is wrong)."""


class Cia402State(enum.Enum):
    """The power state machine's states, as the statusword shows them."""

    NOT_READY_TO_SWITCH_ON = "not ready to switch on"
    SWITCH_ON_DISABLED = "switch on disabled"
    READY_TO_SWITCH_ON = "ready to switch on"
    SWITCHED_ON = "switched on"
    OPERATION_ENABLED = "operation enabled"
    QUICK_STOP_ACTIVE = "quick stop active"
    FAULT_REACTION_ACTIVE = "fault reaction active"
    FAULT = "fault"


# (mask, value) of each state in the statusword (CiA 402, the same table as canopen's p402).
_SW_STATES = (
    (0x4F, 0x00, Cia402State.NOT_READY_TO_SWITCH_ON),
    (0x4F, 0x40, Cia402State.SWITCH_ON_DISABLED),
    (0x6F, 0x21, Cia402State.READY_TO_SWITCH_ON),
    (0x6F, 0x23, Cia402State.SWITCHED_ON),
    (0x6F, 0x27, Cia402State.OPERATION_ENABLED),
    (0x6F, 0x07, Cia402State.QUICK_STOP_ACTIVE),
    (0x4F, 0x0F, Cia402State.FAULT_REACTION_ACTIVE),
    (0x4F, 0x08, Cia402State.FAULT),
)

#: Statusword of each state as a drive reports it (bit 4 voltage enabled where it applies).
STATUSWORD_OF = {
    Cia402State.NOT_READY_TO_SWITCH_ON: 0x0000,
    Cia402State.SWITCH_ON_DISABLED: 0x0040,
    Cia402State.READY_TO_SWITCH_ON: 0x0031,
    Cia402State.SWITCHED_ON: 0x0033,
    Cia402State.OPERATION_ENABLED: 0x0037,
    Cia402State.QUICK_STOP_ACTIVE: 0x0017,
    Cia402State.FAULT_REACTION_ACTIVE: 0x001F,
    Cia402State.FAULT: 0x0008,
}

# Controlword commands (CiA 402).
CW_DISABLE_VOLTAGE = 0x0000
CW_QUICK_STOP = 0x0002
CW_SHUTDOWN = 0x0006
CW_SWITCH_ON = 0x0007
CW_ENABLE_OPERATION = 0x000F
CW_FAULT_RESET = 0x0080


def state_of(statusword: int) -> Cia402State | None:
    """The power state a statusword shows (None: no state matches)."""
    for mask, value, state in _SW_STATES:
        if statusword & mask == value:
            return state
    return None


def command_of(controlword: int) -> str:
    """The device-control command a controlword carries (CiA 402 table of bits 0-3 and 7):
    one of ``fault_reset``, ``disable_voltage``, ``quick_stop``, ``shutdown``, ``switch_on``,
    ``enable_operation``."""
    if controlword & 0x80:
        return "fault_reset"
    if not controlword & 0x02:
        return "disable_voltage"
    if not controlword & 0x04:
        return "quick_stop"
    if not controlword & 0x01:
        return "shutdown"
    if not controlword & 0x08:
        return "switch_on"
    return "enable_operation"


def next_controlword(state: Cia402State | None, enable: bool) -> int:
    """The controlword that moves a drive in `state` one step towards Operation Enabled
    (`enable`) or towards Switched On, where the holding brake holds (not `enable`).

    A drive in Fault gets a fault reset (the rising edge of bit 7: a caller alternates it with
    `CW_DISABLE_VOLTAGE`); Quick Stop Active is left through Switch On Disabled.
    """
    if state in (Cia402State.FAULT, Cia402State.FAULT_REACTION_ACTIVE):
        return CW_FAULT_RESET
    if state in (None, Cia402State.NOT_READY_TO_SWITCH_ON, Cia402State.QUICK_STOP_ACTIVE):
        return CW_DISABLE_VOLTAGE
    if state == Cia402State.SWITCH_ON_DISABLED:
        return CW_SHUTDOWN
    if state == Cia402State.READY_TO_SWITCH_ON:
        return CW_SWITCH_ON
    if state == Cia402State.SWITCHED_ON:
        return CW_ENABLE_OPERATION if enable else CW_SWITCH_ON
    return CW_ENABLE_OPERATION if enable else CW_SWITCH_ON  # operation enabled


def load_eds(path: str | Path, node_id: int) -> canopen.ObjectDictionary:
    """The object dictionary of one drive from its EDS (or DCF) file.

    Parameters
    ----------
    path
        The EDS/DCF file.
    node_id
        The drive's node id (1..127), for the ``$NODEID`` expressions.

    Raises
    ------
    EdsError
        The file does not exist or does not parse, or an object of `REQUIRED` is missing or
        has another type.
    """
    if not 1 <= node_id <= 127:
        raise EdsError(f"node id {node_id} is not a CANopen node id (1..127)")
    p = Path(path)
    if not p.is_file():
        raise EdsError(f"{p}: no such EDS file")
    try:
        od = canopen.import_od(str(p), node_id)
    except Exception as exc:  # the EDS parser raises anything from KeyError to ValueError
        first = str(exc).splitlines()[0] if str(exc) else ""
        raise EdsError(f"{p}: not a readable EDS file ({type(exc).__name__}: {first})") from None
    for (index, sub), dtype in REQUIRED.items():
        try:
            obj = od_var(od, index, sub)
        except (KeyError, TypeError):
            raise EdsError(f"{p}: object 0x{index:04X}:{sub:02X} is missing") from None
        if obj.data_type != dtype:
            got = obj.data_type
            raise EdsError(
                f"{p}: object 0x{index:04X}:{sub:02X} has data type "
                f"{got if got is None else hex(got)}, the loop needs 0x{dtype:04X}"
            )
    for index, sub, _bits in RPDO1_MAPPING + TPDO1_MAPPING + TPDO2_MAPPING:
        if not od_var(od, index, sub).pdo_mappable:
            raise EdsError(f"{p}: object 0x{index:04X} is not PDO-mappable")
    return od


def _is_var(obj: object) -> bool:
    return isinstance(obj, odmod.ODVariable)


def od_var(od: canopen.ObjectDictionary, index: int, sub: int = 0) -> odmod.ODVariable:
    """Object `index` (a variable) or its sub-index `sub` (of a record or array).

    Raises
    ------
    KeyError
        No such object or sub-index, or not a variable.
    """
    obj = od[index]
    if not isinstance(obj, odmod.ODVariable):
        obj = obj[sub]
    if not isinstance(obj, odmod.ODVariable):
        raise KeyError(f"0x{index:04X}:{sub:02X}")
    return obj


def _default(od: canopen.ObjectDictionary, index: int, sub: int = 0) -> int:
    obj = od_var(od, index, sub)
    value = obj.value if obj.value is not None else obj.default
    return int(value) if value is not None else 0


@dataclass(frozen=True)
class DriveScaling:
    """SI units of one drive's integers, by its own factors.

    Attributes
    ----------
    si_per_increment
        Position (and velocity per second) of one encoder increment [m] or [rad]:
        feed per revolution (0x6092, in micrometres or microradians) over increments per
        revolution (0x608F), times 1e-6.
    rated_torque
        The rated torque 0x6076 [N m] or rated force [N] (the object is in mN m or mN).
    """

    si_per_increment: float
    rated_torque: float

    @classmethod
    def from_values(
        cls, increments: int, motor_revs: int, feed: int, shaft_revs: int, rated_milli: int
    ) -> DriveScaling:
        """From the raw objects 0x608F:01/02, 0x6092:01/02 and 0x6076 (see the attributes).

        Raises
        ------
        EdsError
            A zero factor (the drive's units would be undefined).
        """
        if 0 in (increments, motor_revs, feed, shaft_revs, rated_milli):
            raise EdsError(
                "a drive factor is 0 (0x608F encoder resolution, 0x6092 feed constant, "
                "0x6076 rated torque must be positive)"
            )
        per_rev = increments / motor_revs
        feed_per_rev = feed / shaft_revs * 1e-6
        return cls(feed_per_rev / per_rev, rated_milli * 1e-3)

    @classmethod
    def from_od(cls, od: canopen.ObjectDictionary) -> DriveScaling:
        """From the defaults (or DCF values) of the object dictionary."""
        return cls.from_values(
            _default(od, ENCODER_RESOLUTION, 1),
            _default(od, ENCODER_RESOLUTION, 2),
            _default(od, FEED_CONSTANT, 1),
            _default(od, FEED_CONSTANT, 2),
            _default(od, RATED_TORQUE),
        )

    def torque_raw(self, value: float) -> int:
        """Target torque 0x6071 (per mille of the rated torque, int16, clamped) of `value`
        [N m] or [N]."""
        raw = round(value * 1000.0 / self.rated_torque)
        return -32768 if raw < -32768 else 32767 if raw > 32767 else raw

    def torque_si(self, raw: int) -> float:
        """[N m] or [N] of a torque 0x6071 / 0x6077 in per mille."""
        return raw * self.rated_torque / 1000.0

    def position_raw(self, value: float) -> int:
        """Position 0x6064 [increments, int32] of `value` [m] or [rad]."""
        return max(-(2**31), min(2**31 - 1, round(value / self.si_per_increment)))

    def position_si(self, raw: int) -> float:
        """[m] or [rad] of a position 0x6064 [increments]."""
        return raw * self.si_per_increment


class PdoLayout:
    """One PDO's mapped objects packed with one ``struct`` format (little-endian).

    Parameters
    ----------
    mapping
        (index, subindex, bits) per mapped object, in order.
    od
        The object dictionary that gives each object's type.

    Raises
    ------
    EdsError
        An object of another size than its mapping says, or more than 8 bytes in all.
    """

    def __init__(
        self, mapping: Sequence[tuple[int, int, int]], od: canopen.ObjectDictionary
    ) -> None:
        fmt = "<"
        for index, sub, bits in mapping:
            try:
                obj = od_var(od, index, sub)
            except KeyError:
                raise EdsError(f"object 0x{index:04X}:{sub:02X} is not in the EDS") from None
            code = _TYPE_CODES.get(obj.data_type or 0)
            if code is None or struct.calcsize("<" + code) * 8 != bits:
                raise EdsError(f"object 0x{index:04X}:{sub:02X} cannot be mapped with {bits} bits")
            fmt += code
        self.mapping = tuple(mapping)
        self.struct = struct.Struct(fmt)
        if self.struct.size > 8:
            raise EdsError(f"a PDO of {self.struct.size} bytes (classic CAN carries 8)")

    @property
    def size(self) -> int:
        """The PDO's length [bytes]."""
        return self.struct.size

    def map_entries(self) -> list[int]:
        """The values of the mapping object's sub-indices 1.. (0xIIIISSLL)."""
        return [(i << 16) | (s << 8) | bits for i, s, bits in self.mapping]
