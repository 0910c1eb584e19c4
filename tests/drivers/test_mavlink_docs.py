"""docs/mavlink.md states the ids each end uses by default: they are the code's defaults."""

from __future__ import annotations

import inspect
import re
from pathlib import Path

from drivers.mavlink import dialect
from drivers.mavlink.link import ImuSender
from hil.config import Config

DOC = Path(__file__).resolve().parents[2] / "docs" / "mavlink.md"


def _ids(text: str, who: str) -> tuple[int, str, int]:
    found = re.findall(rf"{who} sends as system (\d+), component (MAV_COMP_ID_\w+) \((\d+)\)", text)
    assert len(found) == 1, f"docs/mavlink.md: one statement of the ids {who} sends as: {found}"
    system, name, component = found[0]
    assert getattr(dialect.mavlink, name) == int(component), f"{name} is not {component}"
    return int(system), name, int(component)


def test_the_ids_in_docs_mavlink_md_are_the_defaults() -> None:
    text = " ".join(DOC.read_text(encoding="utf-8").split())  # the statements span lines
    defaults = inspect.signature(ImuSender).parameters
    m = Config().mavlink
    system, _, component = _ids(text, "the IMU")
    assert (system, component) == (
        defaults["source_system"].default,
        defaults["source_component"].default,
    )
    assert (system, component) == (m.imu_system, m.imu_component)  # what the daemon accepts
    system, _, component = _ids(text, "The daemon")
    assert (system, component) == (m.source_system, m.source_component)
