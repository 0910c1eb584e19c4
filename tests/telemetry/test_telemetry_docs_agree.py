"""Statements of docs/telemetry.md checked against the code that they describe."""

from __future__ import annotations

import re
from types import SimpleNamespace

import pytest
from telemetry_helpers import REPO

from hil.config import Config, ZenohConfig, as_dict
from hil.operator.recording import SYNC_INTERVAL_S
from hil.telemetry.auth import REDACTED, ReplayGuard, redact

DOC = (REPO / "docs" / "telemetry.md").read_text(encoding="utf-8")
SECRET = "a-secret-of-at-least-16-characters"


def _flat(text: str) -> str:
    """The doc's text with its line breaks as spaces (sentences wrap)."""
    return re.sub(r"\s+", " ", text)


def test_the_secret_is_shown_as_the_doc_says_in_the_config_answer() -> None:
    shown = re.search(r"the `config` queryable shows it as `([^`]+)`", _flat(DOC))
    assert shown is not None, "docs/telemetry.md no longer says how the secret is shown"
    assert shown.group(1) == REDACTED
    cfg = Config(telemetry=ZenohConfig(commands_enabled=True, command_secret=SECRET))
    # the daemon hands out its configuration through ControllerService.config_dict; called on
    # a stand-in holding only the configuration (no buses, no model)
    from hil.daemon.service import ControllerService

    answer = ControllerService.config_dict(SimpleNamespace(cfg=cfg))  # type: ignore[arg-type]
    assert answer["telemetry"]["command_secret"] == REDACTED  # the key is kept, its value not
    assert SECRET not in repr(answer)
    assert set(answer) == set(as_dict(cfg))  # nothing else left out
    assert redact(answer) == answer  # redacting twice changes nothing
    assert redact({"t": {"command_secret": ""}}) == {"t": {"command_secret": ""}}


def test_a_late_command_is_refused_with_the_text_and_sign_the_doc_shows() -> None:
    example = re.search(
        r"a request 60 s late \(stamped at (\d+), arriving at (\d+)\) is refused with `([^`]+)`",
        _flat(DOC),
    )
    assert example is not None, "docs/telemetry.md no longer shows the refusal of a late request"
    stamped, now, text = float(example.group(1)), float(example.group(2)), example.group(3)
    assert now - stamped == 60.0
    assert ReplayGuard(max_skew_s=5.0).check("n" * 32, stamped, now) == text
    ahead = ReplayGuard(max_skew_s=5.0).check("m" * 32, now + 60.0, now)
    assert ahead is not None and " is +60.000 s from " in ahead  # early is positive


@pytest.mark.parametrize(
    "statement",
    [
        "flushes and fsyncs it every {sync:g} s",
        "**A power cut** loses at most the last {sync:g} s",
    ],
)
def test_the_sync_interval_the_doc_gives_is_the_recorders(statement: str) -> None:
    assert statement.format(sync=SYNC_INTERVAL_S) in _flat(DOC)


def test_the_event_history_the_doc_gives_is_the_publishers() -> None:
    from hil.daemon.telemetry.endpoints import EVENT_HISTORY

    assert f"the last {EVENT_HISTORY} kept for later subscribers" in _flat(DOC)
    assert f"a publication cache of the last {EVENT_HISTORY} events" in _flat(DOC)
