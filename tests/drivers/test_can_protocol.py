"""The CAN protocol: the DBC's layout, the codec's round trips, rejections, assemblers, bus load."""

from __future__ import annotations

import math

import can
import numpy as np
import pytest

from drivers.can.assembly import CommandAssembler, FeedbackAssembler
from drivers.can.busload import bus_load, frame_bits
from drivers.can.dbc import DBC_PATH, load_database
from drivers.can.errors import (
    EncodeError,
    FrameError,
    FrameLengthError,
    FrameTypeError,
    SignalRangeError,
    UnknownFrameError,
)
from drivers.can.estop import EstopLatch
from drivers.can.frames import (
    CommandFrame,
    EstopAction,
    EstopFrame,
    EstopReason,
    FeedbackFrame,
    HeartbeatFrame,
    Node,
    NodeError,
    NodeState,
)
from drivers.can.message import decode_message
from drivers.can.protocol import CanProtocol
from drivers.can.sequence import next_seq, seq_delta, wrap_seq
from drivers.can.stats import LinkStats

# The layout the brief fixes: id -> (name, DLC, sender).
EXPECTED_FRAMES = {
    0x000: ("ESTOP", 4),
    0x011: ("ESTOP_MASS_X", 4),
    0x012: ("ESTOP_MASS_Y", 4),
    0x013: ("ESTOP_YAW", 4),
    0x014: ("ESTOP_ARM", 4),
    0x101: ("MASS_X_CMD", 4),
    0x102: ("MASS_Y_CMD", 4),
    0x103: ("YAW_CMD", 4),
    0x104: ("ARM_CMD_A", 8),
    0x105: ("ARM_CMD_B", 8),
    0x106: ("ARM_CMD_C", 4),
    0x181: ("MASS_X_STATE", 8),
    0x182: ("MASS_Y_STATE", 8),
    **{0x190 + j: (f"ARM_J{j}_STATE", 8) for j in range(1, 8)},
    0x701: ("CONTROLLER_HB", 4),
    0x711: ("MASS_X_HB", 4),
    0x712: ("MASS_Y_HB", 4),
    0x713: ("YAW_ESC_HB", 4),
    0x714: ("ARM_HB", 4),
}

U = np.array([12.34, -250.0, 299.99, 176.0, -176.0, 99.99, -0.01, 0.0, 37.99, -38.0])


@pytest.fixture
def proto() -> CanProtocol:
    return CanProtocol()


def decode_all(proto: CanProtocol, frames: list[tuple[int, bytes]]) -> list:
    return [proto.decode(*f) for f in frames]


# ----- the DBC ------------------------------------------------------------------------------


def test_dbc_has_exactly_the_specified_frames_classic_and_little_endian() -> None:
    db = load_database(DBC_PATH)
    found = {m.frame_id: (m.name, m.length) for m in db.messages}
    assert found == EXPECTED_FRAMES
    for m in db.messages:
        assert not m.is_extended_frame and not m.is_fd, m.name
        for s in m.signals:
            assert s.byte_order == "little_endian", f"{m.name}.{s.name}"


def test_dbc_comments_state_units_and_resolution_of_every_scaled_signal() -> None:
    db = load_database(DBC_PATH)
    for m in db.messages:
        assert m.comment, f"{m.name} has no comment"
        for s in m.signals:
            assert s.comment, f"{m.name}.{s.name} has no comment"
            if s.unit:
                assert f"[{s.unit}]" in s.comment, f"{m.name}.{s.name}: unit missing in comment"
                steps = {f"{s.scale:g}", f"{s.scale:g}".replace("e-0", "e-")}  # 1e-06 or 1e-6
                assert any(f"{x} {s.unit} per bit" in s.comment for x in steps), s.name


def test_node_ids_heartbeat_ids_and_estop_priority(proto: CanProtocol) -> None:
    assert [int(n) for n in Node] == [0x01, 0x11, 0x12, 0x13, 0x14]
    for node in Node:
        assert proto.heartbeat_id(node) == 0x700 + int(node)
        assert proto.frame_name(proto.heartbeat_id(node)).endswith("_HB")
    assert proto.frame_id("ESTOP") == 0 == min(EXPECTED_FRAMES)
    # one ESTOP id per node, 0x000 + node id (CONTROLLER's is 0), all before every other frame
    for node in Node:
        frame = proto.encode_estop(node, EstopAction.STOP, EstopReason.UNSPECIFIED, 0)
        assert frame[0] == (0 if node == Node.CONTROLLER else int(node)) < 0x101


def test_physics_fits_the_ranges(proto: CanProtocol) -> None:
    """Arm torques to 176 N m, mass forces to 300 N, rail +-0.8 m, joints +-pi, fast masses."""
    sig = {(m.name, s.name): s for m in proto.spec.database.messages for s in m.signals}
    assert sig[("ARM_CMD_A", "tau1")].maximum >= 176.0
    assert sig[("MASS_X_CMD", "force")].maximum >= 300.0
    assert sig[("MASS_X_CMD", "force")].minimum <= -300.0
    assert sig[("MASS_X_STATE", "position")].maximum >= 0.8
    assert sig[("ARM_J1_STATE", "position")].maximum >= math.pi
    assert sig[("ARM_J1_STATE", "position")].minimum <= -math.pi
    # 300 N on 10 kg along the whole 1.6 m rail reaches sqrt(2 * 30 * 1.6) = 9.8 m/s.
    assert sig[("MASS_X_STATE", "velocity")].maximum >= math.sqrt(2 * 30.0 * 1.6)


def test_transmit_ids_are_each_nodes_exclusive_frames(proto: CanProtocol) -> None:
    assert proto.transmit_ids(Node.CONTROLLER) == {
        0x000,
        *range(0x101, 0x107),
        0x701,
    }  # ESTOP id 0 is CONTROLLER's own
    assert proto.transmit_ids(Node.MASS_DRIVE_X) == {0x011, 0x181, 0x711}
    assert proto.transmit_ids(Node.ARM) == {0x014, *range(0x191, 0x198), 0x714}


# ----- round trips --------------------------------------------------------------------------


def test_commands_round_trip_within_half_a_resolution_step(proto: CanProtocol) -> None:
    msgs = proto.encode_commands(U, seq=42)
    assert [i for i, _ in msgs] == [0x101, 0x102, 0x103, 0x104, 0x105, 0x106]
    assert [len(d) for _, d in msgs] == [4, 4, 4, 8, 8, 4]
    frames = decode_all(proto, msgs)
    assert all(isinstance(f, CommandFrame) and f.seq == 42 and f.enable for f in frames)
    u = np.full(10, np.nan)
    for f in frames:
        u[list(f.u_index)] = f.values
    np.testing.assert_allclose(u, U, atol=0.005 + 1e-9)  # 0.01 N / 0.01 N m per bit (yaw 0.002)
    assert proto.stats.frames_ok == 6 and proto.stats.clamped == 0


def test_command_resolution_is_0_01_and_0_002_in_yaw(proto: CanProtocol) -> None:
    u = np.zeros(10)
    u[1], u[2], u[0], u[3] = 0.004, 0.006, -0.0051, -0.016  # mass x, mass y, yaw, joint 1
    frames = {f.name: f for f in decode_all(proto, proto.encode_commands(u, 0))}
    assert frames["MASS_X_CMD"].values == (0.0,)
    assert frames["MASS_Y_CMD"].values[0] == pytest.approx(0.01)
    assert frames["YAW_CMD"].values[0] == pytest.approx(-0.006)
    assert frames["ARM_CMD_A"].values[0] == pytest.approx(-0.02)


def test_yaw_torque_range_covers_the_esc_limit(proto: CanProtocol) -> None:
    u = np.zeros(10)
    u[0] = 50.0
    frames = {f.name: f for f in decode_all(proto, proto.encode_commands(u, 0))}
    assert frames["YAW_CMD"].values[0] == pytest.approx(50.0)
    assert proto.stats.clamped == 0
    u[0] = 70.0
    proto.encode_commands(u, 1)
    assert proto.stats.clamped == 1


def test_disabled_commands_carry_zero_and_clear_the_flag(proto: CanProtocol) -> None:
    frames = decode_all(proto, proto.encode_commands(U * 10, seq=7, enable=False))
    assert all(not f.enable for f in frames)
    assert all(v == 0.0 for f in frames for v in f.values)
    assert proto.stats.clamped == 0  # nothing to clamp when nothing is requested


def test_out_of_range_commands_are_clamped_and_counted(proto: CanProtocol) -> None:
    u = U.copy()
    u[1], u[3] = 400.0, -1000.0  # mass x force, tau1
    frames = {f.name: f for f in decode_all(proto, proto.encode_commands(u, 1))}
    assert frames["MASS_X_CMD"].values[0] == pytest.approx(327.67)
    assert frames["ARM_CMD_A"].values[0] == pytest.approx(-327.68)
    assert proto.stats.clamped == 2
    assert proto.last_clamped == ("MASS_X_CMD.force", "ARM_CMD_A.tau1")
    proto.encode_commands(U, 2)
    assert proto.last_clamped == () and proto.stats.clamped == 2


@pytest.mark.parametrize(
    ("u", "seq", "what"),
    [
        (np.r_[np.nan, np.zeros(9)], 0, "YAW_CMD.torque"),
        (np.r_[np.zeros(9), np.inf], 0, "ARM_CMD_C.tau7"),
        (np.zeros(9), 0, "shape"),
        (np.zeros(10), 256, "seq"),
        (np.zeros(10), -1, "seq"),
    ],
)
def test_unencodable_commands_raise(proto: CanProtocol, u: np.ndarray, seq: int, what: str) -> None:
    with pytest.raises(EncodeError, match=what):
        proto.encode_commands(u, seq)


def test_feedback_round_trip_with_resolutions(proto: CanProtocol) -> None:
    qm, qm_dot, qm_force = (
        np.array([0.7999994, -0.123456]),
        np.array([9.8, -0.0004]),
        [299.99, -3.0],
    )
    qr = np.array([math.pi - 1e-6, -math.pi + 1e-6, 1.0, -2.0, 0.5, 0.0, 3.0])
    qr_dot = np.array([2.5, -2.5, 0.001, -0.0016, 0.0, 1.0, -1.0])
    qr_tau = np.array([176.0, -176.0, 100.0, -100.0, 50.5, 38.0, -38.0])
    msgs = proto.encode_feedback(qm, qm_dot, qm_force, qr, qr_dot, qr_tau, seq=255)
    assert [i for i, _ in msgs] == [0x181, 0x182, *range(0x191, 0x198)]
    assert all(len(d) == 8 for _, d in msgs)
    frames = decode_all(proto, msgs)
    assert all(isinstance(f, FeedbackFrame) and f.seq == 255 for f in frames)
    mass = sorted((f for f in frames if f.part == "mass"), key=lambda f: f.index)
    arm = sorted((f for f in frames if f.part == "arm"), key=lambda f: f.index)
    assert [f.sender for f in mass] == [Node.MASS_DRIVE_X, Node.MASS_DRIVE_Y]
    assert all(f.sender == Node.ARM for f in arm)
    np.testing.assert_allclose([f.position for f in mass], qm, atol=0.5e-6 + 1e-12)  # 1e-6 m
    np.testing.assert_allclose([f.velocity for f in mass], qm_dot, atol=0.5e-3 + 1e-12)
    np.testing.assert_allclose([f.effort for f in mass], qm_force, atol=0.005 + 1e-9)  # 0.01 N
    np.testing.assert_allclose([f.position for f in arm], qr, atol=0.5e-6 + 1e-12)  # 1e-6 rad
    np.testing.assert_allclose([f.velocity for f in arm], qr_dot, atol=0.5e-3 + 1e-12)
    np.testing.assert_allclose([f.effort for f in arm], qr_tau, atol=0.005 + 1e-9)
    assert proto.stats.clamped == 0


def test_feedback_out_of_range_is_clamped_and_counted(proto: CanProtocol) -> None:
    msg = proto.encode_mass_state(1, position=1.5, velocity=-50.0, force=0.0, seq=3)
    f = proto.decode(*msg)
    assert isinstance(f, FeedbackFrame) and f.name == "MASS_Y_STATE"
    assert f.position == pytest.approx(1.0) and f.velocity == pytest.approx(-32.768)
    assert proto.stats.clamped == 2
    assert proto.last_clamped == ("MASS_Y_STATE.position", "MASS_Y_STATE.velocity")


def test_per_node_feedback_encoders_match_the_whole_sample(proto: CanProtocol) -> None:
    qr = np.linspace(-1, 1, 7)
    whole = proto.encode_feedback([0.1, 0.2], [0, 0], [1, 2], qr, qr, qr, seq=9)
    parts = [
        proto.encode_mass_state(0, 0.1, 0.0, 1.0, 9),
        proto.encode_mass_state(1, 0.2, 0.0, 2.0, 9),
        *proto.encode_arm_state(qr, qr, qr, 9),
    ]
    assert whole == parts


@pytest.mark.parametrize("node", list(Node))
def test_heartbeat_round_trip(proto: CanProtocol, node: Node) -> None:
    code = NodeError.COMMAND_TIMEOUT | NodeError.SENSOR_FAULT
    msg = proto.encode_heartbeat(node, NodeState.STOPPING, counter=200, error_code=code)
    assert msg[0] == 0x700 + int(node) and len(msg[1]) == 4
    assert proto.decode(*msg) == HeartbeatFrame(node, NodeState.STOPPING, 200, code)


def test_heartbeat_rejects_undefined_error_bits(proto: CanProtocol) -> None:
    with pytest.raises(EncodeError, match="error_code"):
        proto.encode_heartbeat(Node.ARM, NodeState.IDLE, 0, error_code=0x10)


def test_estop_round_trip(proto: CanProtocol) -> None:
    msg = proto.encode_estop(Node.YAW_ESC, EstopAction.STOP, EstopReason.TILT_LIMIT, counter=17)
    assert msg[0] == 0x013 and len(msg[1]) == 4
    frame = proto.decode(*msg)
    assert frame == EstopFrame(Node.YAW_ESC, EstopAction.STOP, EstopReason.TILT_LIMIT, 17)


# ----- rejections ---------------------------------------------------------------------------


def _raw(frame_id: int, data: bytes, **kw: object) -> can.Message:
    return can.Message(arbitration_id=frame_id, data=data, is_extended_id=False, **kw)


@pytest.mark.parametrize(
    ("msg", "error", "words", "counter"),
    [
        (_raw(0x123, bytes(4)), UnknownFrameError, ["0x123", "unknown"], "unknown_id"),
        (
            _raw(0x101, bytes(3)),
            FrameLengthError,
            ["MASS_X_CMD", "DLC 3", "expected 4"],
            "malformed",
        ),
        (
            _raw(0x181, bytes(4)),
            FrameLengthError,
            ["MASS_X_STATE", "DLC 4", "expected 8"],
            "malformed",
        ),
        (
            can.Message(arbitration_id=0x101, data=bytes(4), is_extended_id=True),
            FrameTypeError,
            ["0x00000101", "extended"],
            "malformed",
        ),
        (
            can.Message(arbitration_id=0x101, is_remote_frame=True, dlc=4, is_extended_id=False),
            FrameTypeError,
            ["MASS_X_CMD", "remote"],
            "malformed",
        ),
        (
            can.Message(arbitration_id=0x004, is_error_frame=True, data=bytes(8)),
            FrameTypeError,
            ["error frame"],
            "malformed",
        ),
        (
            _raw(0x711, bytes([9, 0, 0, 0])),
            SignalRangeError,
            ["MASS_X_HB", "state = 9"],
            "out_of_range",
        ),
        (
            _raw(0x711, bytes([1, 0, 0x10, 0])),
            SignalRangeError,
            ["error_code = 16"],
            "out_of_range",
        ),
        (
            _raw(0x102, bytes([0, 0, 5, 0x03])),
            SignalRangeError,
            ["MASS_Y_CMD", "flags"],
            "out_of_range",
        ),
        (
            _raw(0x000, bytes([0x33, 1, 0, 0])),
            SignalRangeError,
            ["ESTOP", "source_node"],
            "out_of_range",
        ),
        (_raw(0x000, bytes([1, 1, 6, 0])), SignalRangeError, ["reason = 6"], "out_of_range"),
        # a clear naming CONTROLLER, on the ARM's ESTOP id: not CONTROLLER's id, rejected
        (
            _raw(0x014, bytes([1, 0, 1, 0])),
            SignalRangeError,
            ["ESTOP_ARM", "source_node = CONTROLLER"],
            "out_of_range",
        ),
        # and the ARM's name on CONTROLLER's id
        (_raw(0x000, bytes([0x14, 1, 0, 0])), SignalRangeError, ["ESTOP"], "out_of_range"),
        # 0x100000 * 1e-6 m = 1.048576 m, past the +-1 m the rail allows.
        (
            _raw(0x181, bytes([0x00, 0x00, 0x10, 0, 0, 0, 0, 0])),
            SignalRangeError,
            ["MASS_X_STATE", "position = 1.04858 m", "[-1, 1]"],
            "out_of_range",
        ),
        # 0x300000 * 1e-6 rad = 3.145728 rad > pi.
        (
            _raw(0x193, bytes([0x00, 0x00, 0x30, 0, 0, 0, 0, 0])),
            SignalRangeError,
            ["ARM_J3_STATE", "position = 3.14573 rad"],
            "out_of_range",
        ),
    ],
)
def test_malformed_frames_raise_one_line_naming_frame_and_problem(
    proto: CanProtocol, msg: can.Message, error: type[FrameError], words: list[str], counter: str
) -> None:
    with pytest.raises(error) as info:
        decode_message(proto, msg)
    text = str(info.value)
    assert "\n" not in text
    for word in words:
        assert word in text
    assert getattr(proto.stats, counter) == 1
    assert proto.stats.frames_ok == 0 and proto.stats.rejected == 1


# ----- sequence counters --------------------------------------------------------------------


def test_seq_arithmetic_wraps() -> None:
    assert next_seq(255) == 0 and next_seq(7) == 8
    assert (
        wrap_seq(0) == 0 and wrap_seq(255) == 255 and wrap_seq(256) == 0 and wrap_seq(1001) == 233
    )
    assert seq_delta(0, 255) == 1 and seq_delta(255, 0) == -1
    assert seq_delta(10, 250) == 16 and seq_delta(127, 0) == 127 and seq_delta(128, 0) == -128


# ----- command assembler --------------------------------------------------------------------


def command_frames(proto: CanProtocol, u: np.ndarray, seq: int, enable: bool = True) -> list:
    return decode_all(proto, proto.encode_commands(u, seq, enable))


def test_command_assembler_reports_a_complete_command_only_at_the_sixth_frame(
    proto: CanProtocol,
) -> None:
    asm = CommandAssembler(proto)
    frames = command_frames(proto, U, 5)
    results = [asm.feed(f) for f in frames]
    assert results[:5] == [None] * 5
    cmd = results[5]
    assert cmd is not None and cmd.seq == 5 and cmd.enable
    np.testing.assert_allclose(cmd.u, U, atol=0.005 + 1e-9)
    assert asm.latest is cmd


def test_command_assembler_tolerates_reordering_within_and_across_periods(
    proto: CanProtocol,
) -> None:
    asm = CommandAssembler(proto)
    a, b = command_frames(proto, U, 10), command_frames(proto, -U, 11)
    # Period 10 in reverse order, interleaved with the first half of period 11.
    order = [a[5], b[0], a[4], b[1], a[3], b[2], a[2], a[1], a[0], b[3], b[4], b[5]]
    done = [c for c in (asm.feed(f) for f in order) if c is not None]
    assert [c.seq for c in done] == [10, 11]
    np.testing.assert_allclose(done[0].u, U, atol=0.005 + 1e-9)
    np.testing.assert_allclose(done[1].u, -U, atol=0.005 + 1e-9)
    assert (asm.stats.duplicates, asm.stats.incomplete, asm.stats.late) == (0, 0, 0)


def test_a_newer_period_completing_first_drops_the_older_one(proto: CanProtocol) -> None:
    asm = CommandAssembler(proto)
    a, b = command_frames(proto, U, 200), command_frames(proto, -U, 201)
    done = [c for c in (asm.feed(f) for f in a[:5] + b + a[5:]) if c is not None]
    assert [c.seq for c in done] == [201]
    assert asm.stats.incomplete == 1 and asm.stats.late == 1


def test_command_assembler_drops_incomplete_older_periods_and_counts_them(
    proto: CanProtocol,
) -> None:
    asm = CommandAssembler(proto)
    for f in command_frames(proto, U, 20)[:5]:  # ARM_CMD_C of period 20 lost
        assert asm.feed(f) is None
    done = [asm.feed(f) for f in command_frames(proto, U, 21)]
    assert done[-1] is not None and done[-1].seq == 21
    assert asm.stats.incomplete == 1 and asm.stats.seq_gaps == 0
    late = command_frames(proto, U, 20)[5]  # the lost frame turns up after all
    assert asm.feed(late) is None
    assert asm.stats.late == 1


def test_command_assembler_reports_duplicates(proto: CanProtocol) -> None:
    asm = CommandAssembler(proto)
    frames = command_frames(proto, U, 30)
    assert asm.feed(frames[0]) is None
    assert asm.feed(frames[0]) is None
    assert asm.stats.duplicates == 1
    results = [asm.feed(f) for f in frames[1:]]
    assert results[-1] is not None
    assert asm.feed(frames[3]) is None  # again, after the period completed
    assert asm.stats.duplicates == 2


def test_command_assembler_across_the_seq_wrap_counts_gaps(proto: CanProtocol) -> None:
    asm = CommandAssembler(proto)
    seqs = []
    for seq in (254, 255, 0, 3):  # 1 and 2 lost entirely
        for f in command_frames(proto, U, seq):
            cmd = asm.feed(f)
        assert cmd is not None
        seqs.append(cmd.seq)
    assert seqs == [254, 255, 0, 3]
    assert asm.stats.seq_gaps == 2 and asm.stats.late == 0


def test_command_assembler_resyncs_when_the_sender_restarts(proto: CanProtocol) -> None:
    asm = CommandAssembler(proto)
    for f in command_frames(proto, U, 100):
        asm.feed(f)
    restarted = [asm.feed(f) for f in command_frames(proto, U, 0)]  # 100 steps back
    assert restarted[-1] is not None and restarted[-1].seq == 0
    assert asm.stats.resyncs == 1


def test_command_assembler_zeroes_disabled_frames(proto: CanProtocol) -> None:
    """A frame with enable = 0 means zero torque, whatever values a sender put in it."""
    asm = CommandAssembler(proto)
    frames = command_frames(proto, U, 1)
    arm_b = proto.spec.frame("ARM_CMD_B").message  # tau4..6 = 5 N m each, but not enabled
    data = arm_b.encode({"tau4": 5.0, "tau5": 5.0, "tau6": 5.0, "seq": 1, "flags": 0})
    disabled = proto.decode(0x105, data)
    assert isinstance(disabled, CommandFrame) and disabled.values == (5.0, 5.0, 5.0)
    frames = [disabled if f.name == "ARM_CMD_B" else f for f in frames]
    cmd = [asm.feed(f) for f in frames][-1]
    assert cmd is not None and not cmd.enable
    assert list(cmd.enabled) == [True] * 6 + [False] * 3 + [True]
    np.testing.assert_array_equal(cmd.u[6:9], 0.0)
    np.testing.assert_allclose(cmd.u[:6], U[:6], atol=0.005 + 1e-9)


# ----- feedback assembler -------------------------------------------------------------------


def feedback_frames(proto: CanProtocol, seq: int, scale: float = 1.0) -> list:
    qr = np.linspace(-1.0, 1.0, 7) * scale
    msgs = proto.encode_feedback(
        np.array([0.3, -0.4]) * scale, [0.1, 0.2], [10.0, -20.0], qr, qr / 2, qr * 100, seq
    )
    return decode_all(proto, msgs)


def test_feedback_assembler_gives_the_sample_with_the_time_of_its_oldest_frame(
    proto: CanProtocol,
) -> None:
    asm = FeedbackAssembler(proto)
    frames = feedback_frames(proto, 7)
    results = [asm.feed(f, t_rx=1.0 + 0.001 * i) for i, f in enumerate(frames)]
    assert results[:8] == [None] * 8
    s = results[8]
    assert s is not None and s.seq == 7
    assert s.node_seq == {Node.MASS_DRIVE_X: 7, Node.MASS_DRIVE_Y: 7, Node.ARM: 7}
    np.testing.assert_allclose(s.qm, [0.3, -0.4], atol=1e-6)
    np.testing.assert_allclose(s.qm_dot, [0.1, 0.2], atol=1e-3)
    np.testing.assert_allclose(s.qm_force, [10.0, -20.0], atol=0.01)
    np.testing.assert_allclose(s.qr, np.linspace(-1, 1, 7), atol=1e-6)
    np.testing.assert_allclose(s.qr_dot, np.linspace(-1, 1, 7) / 2, atol=1e-3)
    np.testing.assert_allclose(s.qr_tau, np.linspace(-1, 1, 7) * 100, atol=0.01)
    assert s.t_oldest == pytest.approx(1.0) and s.t_newest == pytest.approx(1.008)
    assert s.qm.shape == (2,) and s.qr.shape == (7,)


def test_feedback_assembler_answers_lockstep_queries_by_seq(proto: CanProtocol) -> None:
    asm = FeedbackAssembler(proto)
    for f in feedback_frames(proto, 41):
        asm.feed(f, 0.0)
    partial = feedback_frames(proto, 42, scale=2.0)
    for f in partial[:-1]:
        asm.feed(f, 0.1)
    assert asm.has(41) and not asm.has(42)
    assert asm.sample(42) is None
    asm.feed(partial[-1], 0.2)
    s42 = asm.sample(42)
    assert asm.has(42) and s42 is not None and s42.seq == 42
    np.testing.assert_allclose(s42.qm, [0.6, -0.8], atol=1e-6)
    s41 = asm.sample(41)
    assert s41 is not None and s41.qm[0] == pytest.approx(0.3)


def test_feedback_assembler_with_free_running_nodes(proto: CanProtocol) -> None:
    """Each node numbers its own samples: the latest sample mixes seqs and says so."""
    asm = FeedbackAssembler(proto)
    qr = np.zeros(7)
    asm.feed(proto.decode(*proto.encode_mass_state(0, 0.1, 0.0, 0.0, 3)), 0.0)
    asm.feed(proto.decode(*proto.encode_mass_state(1, 0.2, 0.0, 0.0, 200)), 0.0)
    assert asm.latest() is None  # no arm sample yet
    last = None
    for m in proto.encode_arm_state(qr, qr, qr, 77):
        last = asm.feed(proto.decode(*m), 0.0)
    assert last is not None and last.seq is None
    assert last.node_seq == {Node.MASS_DRIVE_X: 3, Node.MASS_DRIVE_Y: 200, Node.ARM: 77}
    assert not asm.has(77)


def test_feedback_assembler_tracks_freshness_per_frame(proto: CanProtocol) -> None:
    asm = FeedbackAssembler(proto)
    for f in feedback_frames(proto, 1):
        asm.feed(f, 10.0)
    for f in feedback_frames(proto, 2):
        if f.name != "ARM_J4_STATE":
            asm.feed(f, 10.2)
    ages = asm.frame_age(now=10.25)
    assert ages["ARM_J4_STATE"] == pytest.approx(0.25)
    assert ages["MASS_X_STATE"] == pytest.approx(0.05)
    assert asm.stale(now=10.25, max_age=0.1) == ("ARM_J4_STATE",)
    assert FeedbackAssembler(proto).frame_age(0.0)["MASS_X_STATE"] == math.inf


def test_feedback_assembler_counts_duplicates_and_gaps_per_node(proto: CanProtocol) -> None:
    stats = LinkStats()
    asm = FeedbackAssembler(proto, stats=stats)
    for seq in (250, 251, 253):
        for f in feedback_frames(proto, seq):
            asm.feed(f, 0.0)
    asm.feed(feedback_frames(proto, 253)[0], 0.0)
    assert stats.seq_gaps == 3  # seq 252 missing from each of the three nodes
    assert stats.duplicates == 1
    assert proto.stats.seq_gaps == 0  # the assembler used the stats it was given


# ----- bus load -----------------------------------------------------------------------------


def test_frame_bits_worst_case_stuffing() -> None:
    assert frame_bits(0) == 47 + 8  # floor(33 / 4) = 8
    assert frame_bits(4) == 95
    assert frame_bits(8) == 135


def test_bus_load_at_200_hz_and_1_mbit_is_37_8_percent() -> None:
    load = bus_load(control_rate=200.0, bitrate=1_000_000)
    # Per period: 4 x 95 + 2 x 135 (commands) + 9 x 135 (feedback) = 1865 bits.
    assert load.bits_per_control_period == 1865
    shares = load.by_schedule()
    assert shares["control"] == pytest.approx(0.373)
    assert shares["cyclic"] == pytest.approx(5 * 95 * 10 / 1e6)  # five heartbeats at 10 Hz
    assert load.load == pytest.approx(0.37775)
    assert load.load <= 0.5
    assert load.max_control_rate(0.5) == pytest.approx((500_000 - 4750) / 1865)  # 265.5 Hz
    assert bus_load(control_rate=266.0).load > 0.5 >= bus_load(control_rate=265.0).load


# ----- ESTOP semantics ----------------------------------------------------------------------


def test_estop_latches_until_the_controller_clears_it(proto: CanProtocol) -> None:
    latch = EstopLatch()

    def feed(node: Node, action: EstopAction, reason: EstopReason, counter: int) -> bool:
        frame = proto.decode(*proto.encode_estop(node, action, reason, counter))
        assert isinstance(frame, EstopFrame)
        return latch.feed(frame)

    assert not latch.latched
    assert feed(Node.ARM, EstopAction.STOP, EstopReason.SENSOR_STALE, 0)
    assert feed(Node.CONTROLLER, EstopAction.STOP, EstopReason.OPERATOR, 0)
    assert (latch.source, latch.reason) == (Node.ARM, EstopReason.SENSOR_STALE)  # the first
    assert feed(Node.ARM, EstopAction.CLEAR, EstopReason.UNSPECIFIED, 1)  # not its to clear
    assert latch.ignored_clears == 1
    assert not feed(Node.CONTROLLER, EstopAction.CLEAR, EstopReason.UNSPECIFIED, 1)
    assert latch.source is None and latch.reason is None


def test_a_single_drive_assembles_only_its_own_frame(proto: CanProtocol) -> None:
    asm = CommandAssembler(proto, frames=("MASS_Y_CMD",))
    results = [asm.feed(f) for f in command_frames(proto, U, 9)]
    done = [r for r in results if r is not None]
    assert len(done) == 1 and results[1] is done[0]  # MASS_Y_CMD is the second frame
    assert list(done[0].enabled) == [False, False, True] + [False] * 7
    np.testing.assert_allclose(done[0].u, np.r_[0.0, 0.0, U[2], np.zeros(7)], atol=0.005)
