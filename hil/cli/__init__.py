"""The ``hil`` command line (`main`: the entry point and its offline subcommands)."""
