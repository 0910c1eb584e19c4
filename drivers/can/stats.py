"""Link counters of the CAN driver, shared by the codec, the assemblers and the bus endpoint."""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields


@dataclass
class LinkStats:
    """Counters a daemon publishes about its CAN link; every field only ever grows.

    One instance may be shared by a :class:`~drivers.can.protocol.CanProtocol`, the assemblers
    and a :class:`~drivers.can.bus.CanEndpoint`, so that the whole link reports in one place.

    Attributes
    ----------
    frames_ok
        Frames decoded without error.
    unknown_id
        Frames whose arbitration id is not in the DBC.
    malformed
        Frames of the wrong type (extended id, remote, error, FD) or with the wrong DLC.
    out_of_range
        Frames with a decoded value outside its DBC range or VAL_ table.
    clamped
        Values our own encoders clamped to the DBC range before sending.
    seq_gaps
        Sequence numbers missing between two consecutive complete frame sets.
    duplicates
        Frames received twice for the same sequence number, with the same payload.
    conflicts
        Frames repeating a sequence number already received for their name with another
        payload: a second sender of that id on the bus.
    incomplete
        Frame sets dropped before all their frames arrived.
    late
        Frames for a sequence number older than the newest complete set.
    resyncs
        Times a sender's counter jumped back far enough to mean a restart.
    undecodable
        Datagrams on a network bus (udp_multicast) that were no CAN frame at all, skipped.
    own_dropped
        Received frames with one of the endpoint's own ids (multicast loopback), dropped.
    send_retries
        Sends retried because the transmit buffer was full.
    send_dropped
        Frames not sent because the transmit buffer stayed full.
    """

    frames_ok: int = 0
    unknown_id: int = 0
    malformed: int = 0
    out_of_range: int = 0
    clamped: int = 0
    seq_gaps: int = 0
    duplicates: int = 0
    conflicts: int = 0
    incomplete: int = 0
    late: int = 0
    resyncs: int = 0
    undecodable: int = 0
    own_dropped: int = 0
    send_retries: int = 0
    send_dropped: int = 0

    def as_dict(self) -> dict[str, int]:
        """Return the counters by name, for telemetry."""
        return asdict(self)

    @property
    def rejected(self) -> int:
        """Received frames that did not decode (unknown id, malformed, out of range)."""
        return self.unknown_id + self.malformed + self.out_of_range

    @classmethod
    def names(cls) -> tuple[str, ...]:
        """The counter names, in declaration order."""
        return tuple(f.name for f in fields(cls))
