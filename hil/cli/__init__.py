"""The ``hil`` command line: `main`, the entry point (``hil``, ``python -m hil.cli``).

`app` holds it, its parser and the offline subcommands (simulate, reproduce, equilibrium,
tune); the other subcommands come from their packages (`app.OTHER_COMMANDS`).
"""

from hil.cli.app import main

__all__ = ["main"]
