"""Law registry and gain validation."""

from __future__ import annotations

import numpy as np
import pytest

from controller.errors import GainError, UnknownLawError
from controller.laws import LAW_NAMES, ProposedLaw
from controller.registry import gain_names, make_law


def test_four_laws_by_name() -> None:
    assert LAW_NAMES == ("pfl", "com-only", "pfl-pd", "proposed")
    assert gain_names("proposed") == ("D", "D_c", "K_c", "D_m", "K_m")
    law = make_law("proposed", {"D": 2, "D_c": 100, "K_c": [4e3, 5e3], "D_m": 4, "K_m": 2})
    assert isinstance(law, ProposedLaw)
    np.testing.assert_array_equal(np.diag(law.K_c), [4e3, 5e3])
    assert law.gains()["K_c"] == [4e3, 5e3]


def test_unknown_law_names_the_choices() -> None:
    with pytest.raises(UnknownLawError, match="unknown law 'lqr'; choose one of pfl, com-only"):
        make_law("lqr", {})


@pytest.mark.parametrize(
    ("gains", "message"),
    [
        ({"D_c": 10}, r"gains.K_c: missing"),
        ({"D_c": 10, "K_c": 5, "K_m": 1}, r"gains.K_m: not a gain of law 'com-only'"),
        ({"D_c": -1, "K_c": 5}, r"gains.D_c must be positive"),
        ({"D_c": float("nan"), "K_c": 5}, r"gains.D_c must be positive and finite"),
        ({"D_c": [1, 2, 3], "K_c": 5}, r"gains.D_c must be a number or a list of 2 numbers"),
        ({"D_c": "x", "K_c": 5}, r"gains.D_c must be a number"),
    ],
)
def test_bad_gains_name_the_field(gains: dict[str, object], message: str) -> None:
    with pytest.raises(GainError, match=message):
        make_law("com-only", gains)  # type: ignore[arg-type]


def test_proposed_requires_time_scale_separation() -> None:
    with pytest.raises(GainError, match=r"D_c, K_c >> D_m, K_m"):
        make_law("proposed", {"D": 2, "D_c": 3, "K_c": 4e3, "D_m": 4, "K_m": 2})
