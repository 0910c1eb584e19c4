"""Feedback plausibility, second senders and undecodable datagrams on the CAN side."""

from __future__ import annotations

from typing import Any

import can
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.can.assembly import FeedbackAssembler, SeqSetTracker
from drivers.can.bus import CanEndpoint
from drivers.can.errors import FrameError
from drivers.can.frames import FeedbackFrame, Node
from drivers.can.message import decode_message
from drivers.can.plausibility import AxisLimits, FeedbackPlausibility
from drivers.can.protocol import CanProtocol
from drivers.can.sequence import wrap_seq
from drivers.can.stats import LinkStats

MASS = AxisLimits(-0.85, 0.85, 10.0, 200.0, 0.005, 0.05)
JOINT = AxisLimits(-3.0, 3.0, 20.0, 1000.0, 0.005, 0.05)
T = 0.005  # [s] the drives' sample period


def mass_frame(seq: int, x: float, v: float, effort: float = 0.0) -> FeedbackFrame:
    return FeedbackFrame("MASS_X_STATE", Node.MASS_DRIVE_X, "mass", 0, x, v, effort, wrap_seq(seq))


def checker() -> FeedbackPlausibility:
    return FeedbackPlausibility({"MASS_X_STATE": MASS}, T)


def test_real_motion_at_the_drive_limit_passes() -> None:
    # 300 N on 10 kg from rest: 30 m/s^2 for 0.4 s, sampled every 5 ms (and at 2x the rate)
    for period in (T, T / 2, 2 * T):
        chk = checker()
        for k in range(int(0.32 / period)):  # until the far end of the rail
            t = k * period
            assert chk.check(k, [mass_frame(k, -0.8 + 15.0 * t * t, 30.0 * t)]), (period, k)


def test_forged_step_of_2_dm_in_one_sample_is_rejected_and_does_not_move_the_reference() -> None:
    chk = checker()
    assert chk.check(10, [mass_frame(10, 0.1, 0.0)])
    assert not chk.check(11, [mass_frame(11, 0.3, 0.0)])  # +0.2 m at rest
    assert chk.rejected["position_step"] == 1 and "position_step" in chk.last_reason
    assert not chk.check(12, [mass_frame(12, 0.3, 40.0 / 4)])  # claims 10 m/s to explain it
    assert chk.rejected["velocity_step"] == 1
    assert chk.check(12, [mass_frame(12, 0.1, 0.0)])  # the real next sample still fits


def test_ranges_and_speed_limits() -> None:
    chk = checker()
    assert not chk.check(0, [mass_frame(0, 0.86, 0.0)])  # beyond 0.8 m travel + 5 cm
    assert not chk.check(0, [mass_frame(0, 0.0, 10.5)])  # above 10 m/s
    assert chk.rejected["range"] == 1 and chk.rejected["velocity"] == 1


def test_a_long_gap_or_a_counter_restart_checks_only_the_ranges() -> None:
    chk = FeedbackPlausibility({"MASS_X_STATE": MASS}, T, window=64)
    assert chk.check(0, [mass_frame(0, 0.0, 0.0)])
    assert chk.check(100, [mass_frame(100, 0.5, 0.0)])  # d = 100 > window
    assert chk.check(90, [mass_frame(90, 0.5, 0.0)])  # backwards: restart


@settings(max_examples=300, deadline=None)
@given(
    x0=st.floats(-0.8, 0.8),
    v=st.floats(-5.0, 5.0),
    jump=st.floats(0.0, 1.0),
    sign=st.sampled_from([-1.0, 1.0]),
)
def test_property_a_jump_beyond_the_bound_is_caught_and_no_jump_passes(
    x0: float, v: float, jump: float, sign: float
) -> None:
    chk = checker()
    assert chk.check(0, [mass_frame(0, x0, v)])
    x1 = x0 + v * T + sign * jump
    if abs(x1) > 0.85:
        return
    # bound: 5 mm + a_max (2T)^2 / 2 = 15 mm, plus |v| T for the period known to 0.5x..2x
    bound = 0.005 + 0.5 * 200 * (2 * T) ** 2 + abs(v) * T
    plausible = chk.check(1, [mass_frame(1, x1, v)])
    if jump > bound + 1e-9:
        assert not plausible
    if jump == 0.0:
        assert plausible


def test_a_repeated_seq_with_another_payload_is_a_conflict_not_a_duplicate() -> None:
    stats = LinkStats()
    sets: SeqSetTracker[int] = SeqSetTracker(["A", "B"], stats)
    assert sets.feed("A", 5, 1).accepted
    assert sets.feed("A", 5, 1) .conflict is False and stats.duplicates == 1  # fmt: skip
    assert sets.feed("A", 5, 2).conflict and stats.conflicts == 1  # pending set
    assert sets.feed("B", 5, 3).complete == {"A": 1, "B": 3}
    assert sets.feed("B", 5, 3).conflict is False and stats.duplicates == 2  # completed set
    assert sets.feed("B", 5, 4).conflict and stats.conflicts == 2
    assert sets.feed("A", 4, 9).conflict is False  # late, never seen: counted late
    assert stats.late == 1


def test_forged_feedback_one_seq_ahead_is_rejected_and_the_real_frame_is_a_conflict() -> None:
    proto = CanProtocol()
    fb = FeedbackAssembler(proto, plausibility=FeedbackPlausibility({"MASS_X_STATE": MASS}, T))

    def sample(seq: int, x: float, t: float) -> None:
        for msg in proto.encode_feedback([x, 0.0], [0, 0], [0, 0], np.zeros(7), np.zeros(7),
                                         np.zeros(7), seq):  # fmt: skip
            frame = proto.decode(*msg)
            assert isinstance(frame, FeedbackFrame)
            fb.feed(frame, t)

    sample(7, 0.1, 1.0)
    assert fb.latest() is not None
    forged = proto.decode(*proto.encode_mass_state(0, 0.3, 0.0, 0.0, 8))  # +0.2 m, seq ahead
    assert isinstance(forged, FeedbackFrame)
    assert fb.feed(forged, 1.004) is None
    assert fb.implausible == {Node.MASS_DRIVE_X: 1.004}
    sample(8, 0.1, 1.005)  # the real sample 8: its x frame repeats seq 8 with another payload
    assert fb.conflicts == {Node.MASS_DRIVE_X: 1.005}
    latest = fb.latest()
    assert latest is not None and latest.qm[0] == pytest.approx(0.1)
    assert set(latest.node_t) == {Node.MASS_DRIVE_X, Node.MASS_DRIVE_Y, Node.ARM}


class _Garbage(can.BusABC):  # type: ignore[misc]
    """A bus whose first datagram is not a CAN frame (as udp_multicast reports it)."""

    def __init__(self) -> None:
        super().__init__(channel="garbage")
        self.calls = 0

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        self.calls += 1
        if self.calls == 1:
            raise can.CanOperationError("could not unpack received message")
        return can.Message(arbitration_id=0x181, data=bytes(8), is_extended_id=False), False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        del msg, timeout


def test_an_undecodable_datagram_is_counted_and_skipped() -> None:
    stats = LinkStats()
    endpoint = CanEndpoint(_Garbage(), (), stats=stats)
    msg = endpoint.recv(0.1)
    assert msg is not None and msg.arbitration_id == 0x181
    assert stats.undecodable == 1
    endpoint.close()


@settings(max_examples=300, deadline=None)
@given(
    arbitration_id=st.integers(0, 0x7FF),
    data=st.binary(min_size=0, max_size=8),
    extended=st.booleans(),
    remote=st.booleans(),
)
def test_property_the_decoder_returns_a_frame_or_raises_frame_error(
    arbitration_id: int, data: bytes, extended: bool, remote: bool
) -> None:
    proto = CanProtocol()
    msg: Any = can.Message(
        arbitration_id=arbitration_id,
        data=data,
        is_extended_id=extended,
        is_remote_frame=remote,
        dlc=len(data),
    )
    try:
        frame = decode_message(proto, msg)
    except FrameError:
        return
    assert not extended and not remote
    assert proto.spec.frame(proto.frame_name(arbitration_id)).length == len(data)
    del frame


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 255), st.floats(-1.0, 1.0)), max_size=60))
def test_property_the_assembler_never_raises_on_any_feedback_order(
    frames: list[tuple[int, float]],
) -> None:
    proto = CanProtocol()
    fb = FeedbackAssembler(proto, plausibility=FeedbackPlausibility({"MASS_X_STATE": MASS}, T))
    for i, (seq, x) in enumerate(frames):
        frame = proto.decode(*proto.encode_mass_state(0, x, 0.0, 0.0, seq))
        assert isinstance(frame, FeedbackFrame)
        fb.feed(frame, float(i))
