"""The mass laws by name: the one place that knows every law, so it imports them all.

It sits above `controller.laws` (the paper's four) and `controller.robust` (which builds on
`controller.damping`), so that no law module has to import another to be found by name.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from controller.errors import UnknownLawError
from controller.gains import ALL_LAW_NAMES, LAW_GAIN_NAMES, check_gains
from controller.laws import ComOnlyLaw, MassLaw, PflLaw, PflPdLaw, ProposedLaw
from controller.robust import RobustLaw

_PAPER_LAWS: dict[str, Callable[..., MassLaw]] = {
    PflLaw.name: PflLaw,
    ComOnlyLaw.name: ComOnlyLaw,
    PflPdLaw.name: PflPdLaw,
    ProposedLaw.name: ProposedLaw,
}


def gain_names(law: str) -> tuple[str, ...]:
    """The gains that law `law` takes."""
    check_law_name(law)
    return LAW_GAIN_NAMES[law]


def check_law_name(law: str) -> None:
    """Raise `UnknownLawError` unless `law` is one of `ALL_LAW_NAMES`."""
    if law not in ALL_LAW_NAMES:
        raise UnknownLawError(f"unknown law {law!r}; choose one of {', '.join(ALL_LAW_NAMES)}")


def make_law(law: str, gains: Mapping[str, Any], where: str = "gains") -> MassLaw:
    """Build the law named `law` from `gains` (numbers or pairs), naming a bad key on error."""
    check_law_name(law)
    if law == RobustLaw.name:
        return RobustLaw.from_gains(gains, where)
    return _PAPER_LAWS[law](**check_gains(law, gains, where))
