"""The precompiled codec equals cantools on every frame of the DBC, both directions."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from drivers.can.dbc import load_database, load_spec
from drivers.can.errors import EncodeError, ProtocolDefinitionError
from drivers.can.fastcodec import compile_database, compile_decoder, compile_frame

DATABASE = load_database()
MESSAGES = sorted(DATABASE.messages, key=lambda m: m.frame_id)
CODECS = compile_database(DATABASE)


def _raw_range(sig: Any) -> tuple[int, int]:
    if sig.is_signed:
        return -(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1
    return 0, (1 << sig.length) - 1


@pytest.mark.parametrize("message", MESSAGES, ids=lambda m: m.name)
def test_decode_equals_cantools_on_random_and_extreme_payloads(message: Any) -> None:
    codec = CODECS[message.frame_id]
    assert codec.signals == tuple(s.name for s in message.signals)
    rng = np.random.default_rng(message.frame_id)
    payloads = [bytes(message.length), b"\xff" * message.length]
    payloads += [rng.bytes(message.length) for _ in range(300)]
    for data in payloads:
        want = message.decode(data, decode_choices=False, scaling=False)
        assert codec.decode_raw(data) == tuple(want[s] for s in codec.signals), data.hex()


@pytest.mark.parametrize("message", MESSAGES, ids=lambda m: m.name)
def test_encode_equals_cantools_over_each_signals_range(message: Any) -> None:
    codec = CODECS[message.frame_id]
    rng = np.random.default_rng(1000 + message.frame_id)
    for trial in range(300):
        values: dict[str, float] = {}
        for sig in message.signals:
            lo, hi = _raw_range(sig)
            raw = lo if trial == 0 else hi if trial == 1 else int(rng.integers(lo, hi + 1))
            # physical values as a sender has them: scaled, and off the grid by a fraction
            phys = raw * sig.scale + sig.offset
            if trial > 2 and sig.scale != 1:
                phys += float(rng.uniform(-0.49, 0.49)) * sig.scale
                phys = min(max(phys, lo * sig.scale + sig.offset), hi * sig.scale + sig.offset)
            values[sig.name] = phys if sig.scale != 1 or sig.offset != 0 else raw
        want = message.encode(values, scaling=True, strict=False)
        assert codec.encode(values) == want, values


def test_encode_refuses_a_raw_value_wider_than_its_bits() -> None:
    message = DATABASE.get_message_by_name("MASS_X_CMD")
    codec = CODECS[message.frame_id]
    values = {s.name: 0 for s in message.signals}
    values["seq"] = 256
    with pytest.raises(EncodeError, match=r"MASS_X_CMD\.seq"):
        codec.encode(values)


def test_big_endian_signals_are_refused() -> None:
    import cantools

    dbc = 'VERSION ""\nBU_: A\nBO_ 1 F: 2 A\n SG_ s : 7|16@0+ (1,0) [0|65535] "" A\n'
    message = cantools.database.load_string(dbc, database_format="dbc").messages[0]
    with pytest.raises(ProtocolDefinitionError, match="little-endian"):
        compile_frame(message)


SPECS = sorted(load_spec().by_id.values(), key=lambda s: s.frame_id)


@pytest.mark.parametrize("spec", SPECS, ids=lambda s: s.name)
def test_checked_decode_scales_as_cantools_and_refuses_what_is_out_of_limits(spec: Any) -> None:
    rng = np.random.default_rng(2000 + spec.frame_id)
    refused = 0
    for _ in range(300):
        data = rng.bytes(spec.length)
        raw = spec.message.decode(data, decode_choices=False, scaling=False)
        inside = all(
            s.raw_min <= raw[n] <= s.raw_max and (s.choices is None or raw[n] in s.choices)
            for n, s in spec.signals.items()
        )
        got = spec.codec.decode(data)
        if not inside:
            assert got is None, data.hex()
            refused += 1
            continue
        want = spec.message.decode(data, decode_choices=False, scaling=True)
        assert got == tuple(want[s] for s in spec.codec.signals), data.hex()
        assert spec.codec.pack(*got) == data  # and back, bit for bit
    if any(s.raw_max - s.raw_min + 1 < 1 << 8 for s in spec.signals.values()):
        assert refused > 0  # random bytes do leave a narrow range


@pytest.mark.parametrize("spec", SPECS, ids=lambda s: s.name)
def test_a_generated_decoder_sees_the_checked_decodes_values_typed_as_asked(spec: Any) -> None:
    names = spec.codec.signals
    exact = compile_decoder(spec.codec, "(" + "".join(f"{{{n}}}, " for n in names) + ")")
    typed = compile_decoder(
        spec.codec, "(" + "".join(f"{{f_{n}}}, {{i_{n}}}, " for n in names) + ")"
    )
    rng = np.random.default_rng(3000 + spec.frame_id)
    for _ in range(200):
        data = rng.bytes(spec.length)
        want = spec.codec.decode(data)
        assert exact(data) == want, data.hex()
        got = typed(data)
        if want is None:
            assert got is None
            continue
        assert got[0::2] == tuple(float(v) for v in want)
        assert got[1::2] == tuple(int(v) for v in want)
        assert all(type(v) is float for v in got[0::2])
        assert all(type(v) is int for v in got[1::2])


def test_a_decoder_naming_a_signal_the_frame_lacks_is_refused() -> None:
    codec = CODECS[DATABASE.get_message_by_name("MASS_X_CMD").frame_id]
    with pytest.raises(ProtocolDefinitionError, match=r"MASS_X_CMD: no signal 'torque'"):
        compile_decoder(codec, "({force}, {torque})")
