"""CanProtocol's encoders and decoder against cantools, the reference, on every frame of the DBC.

`CanProtocol` packs and unpacks through the generated codec (drivers.can.codec); cantools
reads the same DBC and must agree with it on every frame: random in-range values through each
encoder give cantools' payload, and every in-range payload decodes to cantools' values. The
property tests feed the decoder random bytes: it never raises anything but a `FrameError`,
counts each frame exactly once, and rejects (and counts) exactly the values cantools finds
outside their range or VAL_ table.
"""

from __future__ import annotations

from typing import Any

import can
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from description.names import ACTUATORS
from drivers.can.dbc import COMMAND_BINDING, EFFORT_SIGNAL, ESTOP_FRAMES, FrameSpec, feedback_slot
from drivers.can.errors import FrameError, SignalRangeError
from drivers.can.frames import (
    FLAG_ENABLE,
    CommandFrame,
    EstopAction,
    EstopFrame,
    EstopReason,
    FeedbackFrame,
    Frame,
    HeartbeatFrame,
    Node,
    NodeState,
)
from drivers.can.message import decode_message
from drivers.can.protocol import CanProtocol
from drivers.can.sequence import wrap_seq

PROTO = CanProtocol()
SPEC = PROTO.spec
FRAMES = sorted(SPEC.by_id.values(), key=lambda s: s.frame_id)


def reference_payload(spec: FrameSpec, values: dict[str, float]) -> bytes:
    return bytes(spec.message.encode(values, scaling=True, strict=False))


def in_range(spec: FrameSpec, rng: np.random.Generator, trial: int) -> dict[str, float]:
    """Physical values of every signal of `spec`, inside its range (bounds in trials 0 and 1)."""
    out: dict[str, float] = {}
    for name, sig in spec.signals.items():
        if sig.choices is not None:
            raw = sorted(sig.choices)[trial % len(sig.choices)]
        else:
            raw = sig.raw_min if trial == 0 else sig.raw_max if trial == 1 else None
            raw = int(rng.integers(sig.raw_min, sig.raw_max + 1)) if raw is None else raw
        out[name] = sig.conversion.raw_to_scaled(raw, False)
    if spec.kind == "estop":
        out["source_node"] = int(Node[ESTOP_FRAMES[spec.name]])
    return out


def expected_frame(spec: FrameSpec, v: dict[str, Any]) -> Frame:
    """The typed frame of cantools' decoded values, written out by hand."""
    if spec.kind == "command":
        return CommandFrame(
            spec.name,
            int(v["seq"]),
            bool(int(v["flags"]) & FLAG_ENABLE),
            tuple(ACTUATORS.index(a) for _, a in COMMAND_BINDING[spec.name]),
            tuple(float(v[s]) for s, _ in COMMAND_BINDING[spec.name]),
        )
    if spec.kind == "feedback":
        part, index = feedback_slot(spec.name)
        return FeedbackFrame(
            spec.name,
            Node[spec.senders[0]],
            part,
            index,
            float(v["position"]),
            float(v["velocity"]),
            float(v[EFFORT_SIGNAL[part]]),
            int(v["seq"]),
        )
    if spec.kind == "heartbeat":
        return HeartbeatFrame(
            Node[spec.senders[0]], NodeState(v["state"]), int(v["counter"]), v["error_code"]
        )
    return EstopFrame(
        Node(v["source_node"]), EstopAction(v["action"]), EstopReason(v["reason"]), v["counter"]
    )


# ----- decode ---------------------------------------------------------------------------------


@pytest.mark.parametrize("spec", FRAMES, ids=lambda s: s.name)
def test_every_in_range_payload_decodes_to_cantools_values(spec: FrameSpec) -> None:
    proto = CanProtocol()
    rng = np.random.default_rng(spec.frame_id)
    for trial in range(200):
        data = reference_payload(spec, in_range(spec, rng, trial))
        want = spec.message.decode(data, decode_choices=False, scaling=True)
        got = proto.decode(spec.frame_id, data)
        assert got == expected_frame(spec, want), (trial, data.hex())
    assert proto.stats.frames_ok == 200 and proto.stats.rejected == 0


# ----- encode ---------------------------------------------------------------------------------


def test_encode_commands_equals_cantools_for_random_in_range_commands() -> None:
    rng = np.random.default_rng(1)
    for trial in range(300):
        u = np.empty(len(ACTUATORS))
        values: dict[str, dict[str, float]] = {}
        for spec in SPEC.commands:
            v = in_range(spec, rng, trial)
            for (signal, _), i in zip(
                COMMAND_BINDING[spec.name], SPEC.command_index[spec.name], strict=True
            ):
                # off the resolution grid by up to half a step: the rounding must agree too
                step = spec.message.get_signal_by_name(signal).scale
                x = v[signal] + float(rng.uniform(-0.49, 0.49)) * step * (trial > 1)
                u[i] = v[signal] = min(
                    max(x, spec.signals[signal].minimum), spec.signals[signal].maximum
                )
            values[spec.name] = v
        seq = int(rng.integers(0, 256))
        msgs = PROTO.encode_commands(u, seq)
        assert PROTO.last_clamped == ()
        for spec, (frame_id, data) in zip(SPEC.commands, msgs, strict=True):
            ref = values[spec.name] | {"seq": seq, "flags": FLAG_ENABLE}
            assert frame_id == spec.frame_id and len(data) == spec.length
            assert data == reference_payload(spec, ref), (spec.name, ref)


def test_encode_feedback_equals_cantools_for_random_in_range_states() -> None:
    rng = np.random.default_rng(2)
    for trial in range(300):
        seq = int(rng.integers(0, 256))
        cols: list[list[float]] = [[], [], [], [], [], []]
        refs = []
        for spec in SPEC.feedback:
            part, _ = feedback_slot(spec.name)
            v = in_range(spec, rng, trial) | {"seq": seq}
            base = 0 if part == "mass" else 3
            for k, signal in enumerate(("position", "velocity", EFFORT_SIGNAL[part])):
                cols[base + k].append(v[signal])
            refs.append((spec, v))
        msgs = PROTO.encode_feedback(*cols, seq=seq)
        assert PROTO.last_clamped == ()
        for (spec, ref), (frame_id, data) in zip(refs, msgs, strict=True):
            assert frame_id == spec.frame_id
            assert data == reference_payload(spec, ref), (spec.name, ref)


@pytest.mark.parametrize("node", list(Node), ids=lambda n: n.name)
def test_heartbeat_and_estop_encoders_equal_cantools(node: Node) -> None:
    hb = SPEC.by_id[SPEC.heartbeat_id(node)]
    estop = SPEC.frame(next(n for n, s in ESTOP_FRAMES.items() if s == node.name))
    for state in NodeState:
        for code in range(16):
            _, data = PROTO.encode_heartbeat(node, state, wrap_seq(7 * code + int(state)), code)
            ref = {
                "state": int(state),
                "counter": wrap_seq(7 * code + int(state)),
                "error_code": code,
            }
            assert data == reference_payload(hb, ref)
    for action in EstopAction:
        for reason in EstopReason:
            frame_id, data = PROTO.encode_estop(node, action, reason, 200 + int(reason))
            ref = {
                "source_node": int(node),
                "action": int(action),
                "reason": int(reason),
                "counter": 200 + int(reason),
            }
            assert frame_id == estop.frame_id
            assert data == reference_payload(estop, ref)


def test_clamping_is_counted_and_names_the_signal() -> None:
    proto = CanProtocol()
    u = np.zeros(len(ACTUATORS))
    u[ACTUATORS.index("yaw_torque")] = 1e6
    u[ACTUATORS.index("arm_tau7")] = -1e6
    msgs = proto.encode_commands(u, 3)
    assert proto.last_clamped == ("YAW_CMD.torque", "ARM_CMD_C.tau7")
    assert proto.stats.clamped == 2
    decoded = [proto.decode(*m) for m in msgs]
    yaw = next(f for f in decoded if isinstance(f, CommandFrame) and f.name == "YAW_CMD")
    assert yaw.values == (SPEC.frame("YAW_CMD").signals["torque"].maximum,)
    assert proto.last_command is not None and proto.last_command[0] == yaw.values[0]


# ----- property tests: random bytes -------------------------------------------------------------

KNOWN_IDS = st.sampled_from([s.frame_id for s in FRAMES])


@settings(max_examples=600, deadline=None)
@given(frame_id=KNOWN_IDS, data=st.binary(min_size=0, max_size=8))
def test_property_random_bytes_decode_or_are_counted_once(frame_id: int, data: bytes) -> None:
    proto = CanProtocol()
    spec = SPEC.by_id[frame_id]
    try:
        frame = proto.decode(frame_id, data)
    except FrameError:
        frame = None
    s = proto.stats
    assert s.frames_ok + s.rejected == 1
    if len(data) != spec.length:
        assert frame is None and s.malformed == 1
        return
    raw = spec.message.decode(data, decode_choices=False, scaling=False)
    bad = [
        name
        for name, sig in spec.signals.items()
        if not sig.raw_min <= raw[name] <= sig.raw_max
        or (sig.choices is not None and raw[name] not in sig.choices)
    ]
    wrong_source = spec.kind == "estop" and raw["source_node"] != int(Node[ESTOP_FRAMES[spec.name]])
    if bad or wrong_source:
        assert frame is None and s.out_of_range == 1, (bad, data.hex())
    else:
        want = spec.message.decode(data, decode_choices=False, scaling=True)
        assert frame == expected_frame(spec, want)


@settings(max_examples=300, deadline=None)
@given(
    frame_id=st.integers(0, 0x7FF),
    data=st.binary(min_size=0, max_size=8),
    flags=st.tuples(st.booleans(), st.booleans(), st.booleans()),
)
def test_property_random_frames_never_raise_anything_but_frame_error(
    frame_id: int, data: bytes, flags: tuple[bool, bool, bool]
) -> None:
    proto = CanProtocol()
    extended, remote, error = flags
    msg = can.Message(
        arbitration_id=frame_id,
        data=b"" if remote else data,
        dlc=len(data),
        is_extended_id=extended,
        is_remote_frame=remote,
        is_error_frame=error,
    )
    with pytest.raises(FrameError) if extended or remote or error else _maybe_raises():
        decode_message(proto, msg)
    assert proto.stats.frames_ok + proto.stats.rejected == 1


class _maybe_raises:  # noqa: N801 - used like pytest.raises
    """Lets a `FrameError` pass silently, any other exception through."""

    def __enter__(self) -> None:
        return None

    def __exit__(self, exc_type: type[BaseException] | None, *_: object) -> bool:
        return exc_type is not None and issubclass(exc_type, FrameError)


def test_an_out_of_range_value_is_rejected_and_counted_not_clamped() -> None:
    proto = CanProtocol()
    spec = SPEC.frame("MASS_X_STATE")
    sig = spec.signals["position"]
    data = spec.message.encode(
        {"position": sig.raw_max + 1, "velocity": 0, "force": 0, "seq": 1},
        scaling=False,
        strict=False,
    )
    with pytest.raises(SignalRangeError, match="position"):
        proto.decode(spec.frame_id, bytes(data))
    assert proto.stats.out_of_range == 1 and proto.stats.frames_ok == 0
