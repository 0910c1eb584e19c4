"""The IMU receiver's counters: every byte or message it reads lands in exactly one."""

from __future__ import annotations

from dataclasses import dataclass, fields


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
