"""Worst-case bus load of the protocol, computed from the DBC's DLCs and schedules.

Frame length, classic CAN with 11-bit ids, worst-case bit stuffing (Davis, Burns, Bril and
Lukkien, "Controller Area Network (CAN) schedulability analysis: Refuted, revisited and
revised", Real-Time Systems 35(3), 2007, eq. 1 with g = 34)::

    bits(DLC) = 47 + 8 DLC + floor((34 + 8 DLC - 1) / 4)

47 = 34 bits of header and CRC that stuffing can lengthen + 13 that it cannot (CRC delimiter,
ACK slot and delimiter, 7 bits end of frame, 3 bits interframe space). DLC 4: 95 bits, DLC 8:
135 bits. Rates: frames with ``HilSchedule = ControlPeriod`` go once per control period,
frames with a ``GenMsgCycleTime`` at that period (heartbeats: 100 ms), ESTOP only on event
(not part of the periodic load; one ESTOP frame occupies 95 bit times).

    python -m drivers.can.busload --rate 200 --bitrate 1000000
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from dataclasses import dataclass

from drivers.can.dbc import DBC_PATH, ProtocolSpec, load_spec

#: Bits of a classic frame that bit stuffing can lengthen, besides the data (11-bit id).
_STUFFABLE_HEADER_BITS = 34
#: Bits of a classic frame that are never stuffed, interframe space included.
_FIXED_BITS = 13


def frame_bits(dlc: int) -> int:
    """Worst-case length of a classic CAN frame with an 11-bit id, stuff bits and IFS included.

    Parameters
    ----------
    dlc
        Data length, 0..8 [bytes].

    Returns
    -------
    int
        ``47 + 8 dlc + floor((34 + 8 dlc - 1) / 4)`` [bit].
    """
    if not 0 <= dlc <= 8:
        raise ValueError(f"classic CAN DLC must be 0..8, got {dlc}")
    stuffable = _STUFFABLE_HEADER_BITS + 8 * dlc
    return stuffable + _FIXED_BITS + (stuffable - 1) // 4


@dataclass(frozen=True, slots=True)
class FrameLoad:
    """The share of the bus one frame takes.

    Attributes
    ----------
    name, frame_id, dlc
        From the DBC.
    schedule
        ``"control"`` (once per control period), ``"cyclic"`` (its own cycle time) or
        ``"event"``.
    bits
        Worst-case frame length [bit].
    rate
        Frames per second [Hz] (0 for event frames).
    """

    name: str
    frame_id: int
    dlc: int
    schedule: str
    bits: int
    rate: float

    @property
    def bits_per_second(self) -> float:
        """[bit/s]."""
        return self.bits * self.rate


@dataclass(frozen=True, slots=True)
class BusLoad:
    """Worst-case periodic load of the bus.

    Attributes
    ----------
    bitrate
        [bit/s].
    control_rate
        [Hz].
    frames
        Every DBC frame, in id order.
    """

    bitrate: int
    control_rate: float
    frames: tuple[FrameLoad, ...]

    @property
    def bits_per_second(self) -> float:
        """Total of the periodic frames [bit/s]."""
        return sum(f.bits_per_second for f in self.frames)

    @property
    def load(self) -> float:
        """Fraction of the bus's time used, 0..1 (may exceed 1: overloaded)."""
        return self.bits_per_second / self.bitrate

    def by_schedule(self) -> dict[str, float]:
        """Fraction of the bus used by each schedule (control, cyclic, event)."""
        out: dict[str, float] = {}
        for f in self.frames:
            out[f.schedule] = out.get(f.schedule, 0.0) + f.bits_per_second / self.bitrate
        return out

    @property
    def bits_per_control_period(self) -> int:
        """Bits of all frames sent once per control period [bit]."""
        return sum(f.bits for f in self.frames if f.schedule == "control")

    def max_control_rate(self, limit: float = 0.5) -> float:
        """Highest control rate whose load stays within ``limit`` (fraction) [Hz]."""
        fixed = sum(f.bits_per_second for f in self.frames if f.schedule != "control")
        return max(0.0, (limit * self.bitrate - fixed) / self.bits_per_control_period)


def bus_load(
    control_rate: float = 200.0, bitrate: int | None = None, spec: ProtocolSpec | None = None
) -> BusLoad:
    """Compute the worst-case load of the protocol's periodic frames.

    Parameters
    ----------
    control_rate
        Commands and feedback per second [Hz].
    bitrate
        Bus bitrate [bit/s]; the DBC's ``Baudrate`` attribute (1 Mbit/s) by default.
    spec
        The protocol; the package's DBC by default.
    """
    if control_rate <= 0:
        raise ValueError(f"control rate must be positive, got {control_rate}")
    spec = spec if spec is not None else load_spec(DBC_PATH)
    rate_bits = bitrate if bitrate is not None else spec.bitrate
    if rate_bits is None or rate_bits <= 0:
        raise ValueError("bitrate must be positive (none given and none in the DBC)")
    frames = []
    for f in spec.by_id.values():
        if f.control_periodic:
            schedule, rate = "control", control_rate
        elif f.cycle_time:
            schedule, rate = "cyclic", 1.0 / f.cycle_time
        else:
            schedule, rate = "event", 0.0
        frames.append(FrameLoad(f.name, f.frame_id, f.length, schedule, frame_bits(f.length), rate))
    return BusLoad(bitrate=int(rate_bits), control_rate=control_rate, frames=tuple(frames))


def format_table(load: BusLoad, limit: float = 0.5) -> str:
    """The breakdown as a Markdown table plus totals, as docs/can-protocol.md shows it."""
    lines = [
        f"Worst-case bus load at {load.control_rate:g} Hz control rate, "
        f"{load.bitrate / 1e6:g} Mbit/s (bit stuffing worst case, 11-bit ids)",
        "",
        "| frame | id | DLC | bits | schedule | rate [Hz] | bit/s | load [%] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for f in load.frames:
        lines.append(
            f"| {f.name} | 0x{f.frame_id:03X} | {f.dlc} | {f.bits} | {f.schedule} | "
            f"{f.rate:g} | {f.bits_per_second:g} | {100 * f.bits_per_second / load.bitrate:.3f} |"
        )
    lines.append("")
    for schedule, share in load.by_schedule().items():
        lines.append(f"- {schedule}: {100 * share:.3f} %")
    lines += [
        f"- total: {load.bits_per_second:g} bit/s = {100 * load.load:.3f} % of the bus",
        f"- bits per control period: {load.bits_per_control_period}",
        f"- highest control rate within {100 * limit:g} %: {load.max_control_rate(limit):.1f} Hz",
    ]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Print the bus-load breakdown; exit status 1 when the load exceeds ``--limit``."""
    parser = argparse.ArgumentParser(
        prog="python -m drivers.can.busload", description="Worst-case CAN bus load."
    )
    parser.add_argument("--rate", type=float, default=200.0, help="control rate [Hz]")
    parser.add_argument("--bitrate", type=int, default=None, help="bitrate [bit/s] (DBC's)")
    parser.add_argument("--limit", type=float, default=0.5, help="largest acceptable load")
    args = parser.parse_args(argv)
    try:
        load = bus_load(args.rate, args.bitrate)
    except ValueError as exc:
        parser.error(str(exc))
    print(format_table(load, args.limit))
    return 0 if load.load <= args.limit else 1


if __name__ == "__main__":
    sys.exit(main())
