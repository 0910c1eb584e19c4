"""The operator's tools: what a laptop that watches, records, plots or commands a daemon runs.

The core install (no extra); none of the physics, the daemon or the desk (an import-linter
contract and tests/telemetry/test_no_physics.py keep it so).

- `client`: subscribe, query, send commands;
- `recording`: MCAP recordings, CSV export;
- `live`: the text of the live view;
- `figures`: the paper-style figure of a run (``hil plot``, and the desk's runs);
- `scene`, `scene_figure`: the 3D scene of a state, and its still figure;
- `foxglove_bridge`, `foxglove_cli`: ``hil foxglove``;
- `cli`: the ``hil telemetry``, ``record``, ``plot`` and ``command`` subcommands.
"""
