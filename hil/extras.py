"""Install roles: which extra of ``pendulum-hil`` brings which optional dependency.

The core install is the operator's (the telemetry tools); the extras add the platform's daemon
(``platform``), the engineer's desk with the MuJoCo plant (``desk``, which includes
``platform``) and Dask (``campaign``); pyproject.toml lists them, README.md "Install by role"
says who installs which. `missing_extra` turns the `ModuleNotFoundError` of a subcommand run
without its extra into the one line that says what to install.
"""

from __future__ import annotations

#: Optional dependency (its import name) -> the extra that installs it.
EXTRA_OF_MODULE: dict[str, str] = {
    "mujoco": "desk",
    "pinocchio": "platform",
    "scipy": "platform",
    "can": "platform",
    "cantools": "platform",
    "pymavlink": "platform",
    "serial": "platform",
    "dask": "campaign",
    "distributed": "campaign",
}

#: Dependencies of the core install (import name): missing only from a broken install.
CORE_MODULES = frozenset({"numpy", "zenoh", "msgpack", "msgspec", "mcap", "matplotlib"})

#: Subcommand -> the extra it needs as a whole (the others need only the core install).
EXTRA_OF_COMMAND: dict[str, str] = {
    "run": "platform",
    "equilibrium": "platform",
    "tune": "platform",
    "analyze": "platform",
    "identify": "platform",
    "simulate": "desk",
    "reproduce": "desk",
    "plant": "desk",
    "demo": "desk",
    "campaign": "desk",
}

#: ``desk`` installs everything ``platform`` does.
_RANK = {"platform": 1, "desk": 2}


def missing_extra(command: str, module: str | None) -> str | None:
    """The one-line error for `command` failing to import `module`; None if not ours to name.

    Parameters
    ----------
    command : str
        The subcommand that ran (``""`` when none was named).
    module : str or None
        `ModuleNotFoundError.name`: the module that is missing (dotted; its top level counts).

    Returns
    -------
    str or None
        For example ``"simulate needs the 'desk' extra (mujoco is missing; pip install
        'pendulum-hil[desk]')"``; None for a module that no extra installs (a bug, not an
        install's gap: the traceback then stays).
    """
    top = (module or "").split(".")[0]
    what = command or "hil"
    if top in CORE_MODULES:
        return f"{what} needs {top}, a dependency of the core install (pip install pendulum-hil)"
    extra = EXTRA_OF_MODULE.get(top)
    if extra is None:
        return None
    wanted = EXTRA_OF_COMMAND.get(command)
    if extra in _RANK and wanted in _RANK and _RANK[wanted] > _RANK[extra]:
        extra = wanted
    install = f"pip install 'pendulum-hil[{extra}]'"
    return f"{what} needs the '{extra}' extra ({top} is missing; {install})"
