"""The generated codec (drivers.can.codec) is the DBC's and equals cantools on every frame."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cantools
import numpy as np
import pytest

from drivers.can import codec, codegen
from drivers.can.dbc import DBC_PATH, load_database, load_spec
from drivers.can.errors import EncodeError, ProtocolDefinitionError
from drivers.can.protocol import CanProtocol

DATABASE = load_database()
MESSAGES = sorted(DATABASE.messages, key=lambda m: m.frame_id)
SPECS = sorted(load_spec().by_id.values(), key=lambda s: s.frame_id)


def test_the_checked_in_module_is_what_the_dbc_gives() -> None:
    assert codegen.render(DBC_PATH) == Path(codec.__file__).read_text(), (
        "drivers/can/codec.py is stale: run python -m drivers.can.codegen"
    )
    assert codegen.main(["--check"]) == 0


def test_a_changed_dbc_makes_the_module_stale_and_the_protocol_refuse_it(tmp_path: Path) -> None:
    changed = tmp_path / "changed.dbc"
    text = DBC_PATH.read_text()
    changed.write_text(
        text.replace("SG_ seq : 16|8@1+ (1,0) [0|255]", "SG_ seq : 16|8@1+ (1,0) [0|200]", 1)
    )
    assert changed.read_text() != text
    assert codegen.main(["--check", "--dbc", str(changed)]) == 1
    with pytest.raises(ProtocolDefinitionError, match="codegen"):
        CanProtocol(changed)


def _raw_range(sig: Any) -> tuple[int, int]:
    if sig.is_signed:
        return -(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1
    return 0, (1 << sig.length) - 1


@pytest.mark.parametrize("message", MESSAGES, ids=lambda m: m.name)
def test_decode_raw_equals_cantools_on_random_and_extreme_payloads(message: Any) -> None:
    frame = codec.CODECS[message.frame_id]
    assert frame.signals == tuple(s.name for s in message.signals)
    rng = np.random.default_rng(message.frame_id)
    payloads = [bytes(message.length), b"\xff" * message.length]
    payloads += [rng.bytes(message.length) for _ in range(300)]
    for data in payloads:
        want = message.decode(data, decode_choices=False, scaling=False)
        assert frame.decode_raw(data) == tuple(want[s] for s in frame.signals), data.hex()


@pytest.mark.parametrize("message", MESSAGES, ids=lambda m: m.name)
def test_encode_equals_cantools_over_each_signals_range(message: Any) -> None:
    frame = codec.CODECS[message.frame_id]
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
        assert frame.encode(values) == want, values


def test_encode_refuses_a_raw_value_wider_than_its_bits() -> None:
    frame = codec.CODECS[DATABASE.get_message_by_name("MASS_X_CMD").frame_id]
    values = {s: 0.0 for s in frame.signals}
    values["seq"] = 256
    with pytest.raises(EncodeError, match=r"MASS_X_CMD\.seq"):
        frame.encode(values)


def test_the_generator_refuses_big_endian_signals(tmp_path: Path) -> None:
    dbc = DBC_PATH.read_text().replace(
        " SG_ force : 0|16@1- (0.01,0)", " SG_ force : 7|16@0- (0.01,0)", 1
    )
    assert "@0-" in dbc
    path = tmp_path / "big_endian.dbc"
    path.write_text(dbc)
    cantools.database.load_file(str(path))  # a valid DBC, only not one the generator takes
    with pytest.raises(ProtocolDefinitionError, match="little-endian"):
        codegen.render(path)


@pytest.mark.parametrize("spec", SPECS, ids=lambda s: s.name)
def test_checked_decode_scales_as_cantools_and_refuses_what_is_out_of_limits(spec: Any) -> None:
    frame = codec.CODECS[spec.frame_id]
    rng = np.random.default_rng(2000 + spec.frame_id)
    refused = 0
    for _ in range(300):
        data = rng.bytes(spec.length)
        raw = spec.message.decode(data, decode_choices=False, scaling=False)
        inside = all(
            s.raw_min <= raw[n] <= s.raw_max and (s.choices is None or raw[n] in s.choices)
            for n, s in spec.signals.items()
        )
        got = frame.decode(data)
        if not inside:
            assert got is None, data.hex()
            assert codec.FRAMES[spec.frame_id][1](data) is None  # the typed decoder agrees
            refused += 1
            continue
        want = spec.message.decode(data, decode_choices=False, scaling=True)
        assert got == tuple(want[s] for s in frame.signals), data.hex()
        assert frame.pack(*got) == data  # and back, bit for bit
    if any(s.raw_max - s.raw_min + 1 < 1 << 8 for s in spec.signals.values()):
        assert refused > 0  # random bytes do leave a narrow range
