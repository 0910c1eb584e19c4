"""The ``hil`` command line: one entry point, one subcommand per job.

Every user error (bad argument, bad config, impossible target) is one line on stderr,
``hil: error: ...``, and exit status 2; no traceback. So is a subcommand run on an install
without its extra (`hil.extras`).

Light at import: ``hil --help`` and ``hil <command> --help`` build their parsers without the
physics (no MuJoCo, pinocchio, matplotlib); each command imports what it needs when it runs,
and the subcommands of `OTHER_COMMANDS` come from their modules only when named.
"""

from __future__ import annotations

import argparse
import importlib
import re
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import NoReturn

from hil.cli_args import MAX_DURATION_S, bounded, range_text
from hil.cli_args import parse_angle as parse_angle
from hil.cli_args import parse_list as parse_list
from hil.errors import HilError, UsageError
from hil.extras import missing_extra

#: ``--duration`` of the offline commands: (0, MAX_DURATION_S] simulated seconds.
DURATION = bounded(float, 0.0, MAX_DURATION_S, lo_open=True)
DURATION_RANGE = range_text(0.0, MAX_DURATION_S, lo_open=True)


_EXPECTED_ONE = re.compile(r"^argument (\S+): expected one argument$")


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors and exit status 2, and values that start with a minus.

    argparse reads ``--qr-des -0.6,1.2,...`` as an option without its value (only plain
    negative numbers pass); this parser gives such a word to the option before it when that
    option takes one value and the word is none of the parser's options, as
    ``--qr-des=-0.6,1.2,...`` does.
    """

    def parse_known_args(  # type: ignore[override]
        self, args: Sequence[str] | None = None, namespace: argparse.Namespace | None = None
    ) -> tuple[argparse.Namespace, list[str]]:
        words = sys.argv[1:] if args is None else list(args)
        return super().parse_known_args(self._join_minus_values(words), namespace)

    def _join_minus_values(self, words: list[str]) -> list[str]:
        """`words` with ``--opt -VALUE`` written ``--opt=-VALUE`` for this parser's options."""
        options = self._option_string_actions
        out: list[str] = []
        i = 0
        while i < len(words):
            word = words[i]
            if word == "--":
                out.extend(words[i:])
                break
            action = options.get(word)
            if action is not None and action.nargs is None and i + 1 < len(words):
                value = words[i + 1]
                if value.startswith("-") and value != "--" and value.split("=")[0] not in options:
                    out.append(f"{word}={value}")
                    i += 2
                    continue
            out.append(word)
            i += 1
        return out

    def error(self, message: str) -> NoReturn:
        m = _EXPECTED_ONE.match(message)
        if m:
            option = m.group(1).split("/")[-1]
            message += f" (a value that starts with '-' is written {option}=VALUE)"
        raise UsageError(f"{self.prog}: {message}")


def _add_config(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", metavar="FILE", help="TOML configuration (see config/example.toml)")


def _cmd_simulate(args: argparse.Namespace) -> int:
    import numpy as np

    from hil.config import load_config
    from hil.desk.run_args import checked_law, initial_tilt
    from hil.desk.simulate import Scenario, simulate
    from hil.progress import Progress

    cfg = load_config(args.config)
    law = checked_law(args.law or cfg.controller.law)
    qr = parse_list(args.qr_des, 7, "--qr-des") if args.qr_des else np.array(cfg.controller.qr_des)
    gamma = (
        parse_angle(args.gamma_des, "--gamma-des") if args.gamma_des else cfg.controller.gamma_des
    )
    roll, pitch = initial_tilt(args)
    if args.log_every < 1:
        raise UsageError(f"--log-every must be a positive whole number, got {args.log_every}")
    scenario = Scenario(
        duration=args.duration,
        gamma_des=gamma,
        qr_des=tuple(float(v) for v in qr),
        initial_roll=roll,
        initial_pitch=pitch,
    )
    res = simulate(
        cfg,
        law,
        scenario,
        args.out,
        progress=Progress(f"simulate {law}"),
        wire=args.wire,
        log_every=args.log_every,
        figure=not args.no_figure,
    )
    m = res.metrics
    wrote = res.log_path if res.figure_path is None else f"{res.log_path} and {res.figure_path}"
    print(f"law {law}: wrote {wrote}")
    print(
        f"last {m.window:.0f} s: max|x_c| {m.xc_max:.2e} m, max|phi| {m.phi_max:.2e} rad, "
        f"max|q_m - q_m*| {m.qm_err_max:.3f} m, q_m* = [{res.targets.qm_star[0]:.6f}, "
        f"{res.targets.qm_star[1]:.6f}] m; saturations: controller {res.controller_saturations}, "
        f"plant {res.plant_saturations}"
    )
    return 0


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from hil.config import load_config
    from hil.desk.analysis import verdict
    from hil.desk.reproduce import PAPER_SCENARIO, reproduce

    cfg = load_config(args.config)
    outcomes = reproduce(cfg, args.out, replace(PAPER_SCENARIO, duration=args.duration))
    for o in outcomes:
        v = verdict(o.law, o.metrics)
        print(f"{o.law:9s} {'matches' if v.matches else 'DIFFERS'}: {v.observed}")
    print(f"wrote {Path(args.out) / 'summary.md'}")
    return 0


def _cmd_equilibrium(args: argparse.Namespace) -> int:
    import numpy as np

    from hil.config import load_config
    from hil.daemon.factory import build_controller

    cfg = load_config(args.config)
    qr = parse_list(args.qr_des, 7, "--qr-des") if args.qr_des else np.array(cfg.controller.qr_des)
    gamma = parse_angle(args.gamma_des, "--gamma-des") if args.gamma_des else 0.0
    ctrl = build_controller(cfg, qr_des=qr, gamma_des=gamma)
    qm = ctrl.targets.qm_star
    print(f"q_m* = [{qm[0]:.6f}, {qm[1]:.6f}] m")
    return 0


def _cmd_tune(args: argparse.Namespace) -> int:
    from controller.registry import make_law
    from controller.tuning import (
        closed_loop_matrix,
        decay_rate,
        default_output_gains,
        phi_pole_placement,
        slowest_modes,
        tune_proposed,
    )
    from hil.config import load_config
    from hil.daemon.factory import build_controller, output_gains
    from hil.progress import Progress

    if args.law == "robust":
        from hil.desk.analyze import cmd_tune_robust

        return cmd_tune_robust(args)
    if args.law != "proposed":
        raise UsageError(
            f"--law: tune designs 'proposed' (and the paper's variations) or "
            f"'robust', got {args.law!r}"
        )
    cfg = load_config(args.config)
    ctrl = build_controller(cfg, law="proposed")
    dyn, tg = ctrl.dynamics, ctrl.targets
    og = output_gains(cfg) if args.keep_output_gains else default_output_gains()
    phi = phi_pole_placement(dyn, tg, omega=args.omega_phi, zeta=args.zeta_phi)
    prog = Progress("tune proposed", unit="evaluations")
    res = tune_proposed(
        dyn,
        tg,
        og,
        separation=args.separation,
        max_evaluations=args.evaluations,
        progress=lambda n, r: prog(n, args.evaluations) if n % 20 == 0 else None,
    )
    prog(res.evaluations, res.evaluations)
    g = res.gains
    laws = {
        "pfl": {"D_phi": phi["D_phi"][0], "K_phi": phi["K_phi"][0]},
        "com-only": {"D_c": g["D"] * g["D_c"], "K_c": g["D"] * g["K_c"]},
        "pfl-pd": {
            "D_phi": phi["D_phi"][0],
            "K_phi": phi["K_phi"][0],
            "D_m": g["D_m"],
            "K_m": g["K_m"],
        },
        "proposed": g,
    }
    print("# gains from `hil tune` (linearization at the equilibrium of the configured targets)")
    print(f"[gains]\nD_gamma = {og.D_gamma:g}\nK_gamma = {og.K_gamma:g}")
    print(f"D_r = [{', '.join(f'{v:g}' for v in og.D_r)}]")
    print(f"K_r = [{', '.join(f'{v:g}' for v in og.K_r)}]")
    for law, gains in laws.items():
        A = closed_loop_matrix(type(ctrl)(dyn, make_law(law, gains), og, tg))
        rate, modes = decay_rate(A), slowest_modes(A, 2)
        print(
            f"\n[gains.{law}]  # slowest decay {rate:.4f} 1/s; slowest modes "
            + ", ".join(f"{z.real:+.4f}{z.imag:+.4f}j" for z in modes)
        )
        for k, v in gains.items():
            print(f"{k} = {v:.6g}")
    return 0


def add_box_options(p: argparse.ArgumentParser) -> None:
    """The uncertainty box's options (`hil.desk.analyze`), without importing it at start-up."""
    from hil.desk.analyze import add_box_options as add

    add(p)


#: The subcommands that other modules add, in ``hil --help`` order: name -> (the module whose
#: ``register(sub)`` adds it, its help line). A module is imported only for its own subcommand
#: (or for the full parser); ``hil --help`` lists the others by these lines, which
#: tests/hil/test_cli_lazy.py keeps equal to the modules' own.
OTHER_COMMANDS: dict[str, tuple[str, str]] = {
    "run": ("hil.daemon.cli", "the controller daemon (systemd Type=notify service)"),
    "plant": ("hil.desk.plant_cli", "the MuJoCo virtual plant playing the CAN drives and the IMU"),
    "demo": ("hil.desk.demo", "the whole HIL chain on the paper's scenario (make demo)"),
    "telemetry": ("hil.operator.cli", "live view of a running daemon's telemetry (zenoh)"),
    "record": ("hil.operator.cli", "record the telemetry stream to MCAP (and CSV)"),
    "plot": ("hil.operator.cli", "paper-style figure of a recording (MCAP or CSV)"),
    "command": (
        "hil.operator.cli",
        "send a signed command to a daemon (needs telemetry.commands_enabled)",
    ),
    "foxglove": (
        "hil.operator.foxglove_cli",
        "serve a daemon's telemetry and 3D scene to Foxglove (WebSocket, ws://127.0.0.1:8765)",
    ),
    "campaign": (
        "hil.desk.campaign",
        "many offline runs on perturbed plants and IMUs: settled share, settling times",
    ),
    "analyze": (
        "hil.desk.analyze",
        "linearize the loop over the uncertainty set (eigenvalues, noise gain)",
    ),
    "identify": (
        "hil.desk.identify",
        "estimate wire length, mass shares and CoM offset from a recording (MCAP or CSV)",
    ),
}


def _add_other_commands(sub: argparse._SubParsersAction, only: str | None) -> None:  # type: ignore[type-arg]
    """Register `OTHER_COMMANDS`: all (`only` None), or `only`'s module and stubs for the rest."""
    wanted = [m for n, (m, _) in OTHER_COMMANDS.items() if only is None or n == only]
    for module in dict.fromkeys(wanted):
        importlib.import_module(module).register(sub)
    for name, (_, help_line) in OTHER_COMMANDS.items():
        if name not in sub.choices:
            sub.add_parser(name, help=help_line, add_help=False)


def _command_in(argv: Sequence[str]) -> str:
    """The subcommand `argv` names ("" for none): the first word that is not an option."""
    return next((a for a in argv if not a.startswith("-")), "")


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The argument parser of ``hil`` (also used for the docs).

    `only`: build that subcommand of `OTHER_COMMANDS` in full and list the others by name and
    help line without importing their modules ("": none in full); None: every one in full.
    """
    parser = _Parser(prog="hil", description="pendulum-hil: oscillation damping controller service")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    _add_simulate(sub)
    _add_reproduce(sub)
    _add_equilibrium(sub)
    _add_tune(sub)
    _add_other_commands(sub, only)
    return parser


def _add_simulate(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Register ``hil simulate``: one law's offline closed loop."""
    p = sub.add_parser("simulate", help="offline closed loop of one law (MuJoCo plant)")
    p.add_argument(
        "--law",
        help="robust, or the paper's pfl, com-only, pfl-pd, proposed (default: the config's)",
    )
    p.add_argument(
        "--duration", type=DURATION, default=60.0, help=f"simulated seconds, {DURATION_RANGE} (60)"
    )
    p.add_argument("--qr-des", help="arm targets q1,..,q7 [rad]; pi/4 style allowed")
    p.add_argument("--gamma-des", help="yaw target [rad]")
    p.add_argument("--initial-roll", default="0", help="initial roll [rad]")
    p.add_argument("--initial-pitch", default="0", help="initial pitch [rad]")
    p.add_argument(
        "--wire",
        action="store_true",
        help="pass sensing and commands through the CAN/MAVLink encodings",
    )
    p.add_argument(
        "--log-every",
        type=int,
        default=1,
        metavar="N",
        help="write every N-th control period to log.csv (>= 1; 1: all; the figure and the "
        "printed metrics use every period)",
    )
    p.add_argument(
        "--no-figure",
        action="store_true",
        help="draw no <law>.png (batch runs: the figure costs about as much as a 20 s loop)",
    )
    _add_config(p)
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.set_defaults(func=_cmd_simulate)


def _add_reproduce(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Register ``hil reproduce``: the paper's scenario for every law."""
    p = sub.add_parser("reproduce", help="the paper's scenario for all four laws + summary.md")
    p.add_argument(
        "--duration",
        type=DURATION,
        default=90.0,
        help=f"simulated seconds per law, {DURATION_RANGE} (90)",
    )
    _add_config(p)
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.set_defaults(func=_cmd_reproduce)


def _add_equilibrium(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Register ``hil equilibrium``: the balancing mass position of a posture."""
    p = sub.add_parser("equilibrium", help="print the balancing mass position q_m*")
    p.add_argument("--qr-des", help="arm posture q1,..,q7 [rad] (default: the config's)")
    p.add_argument("--gamma-des", help="yaw [rad] (does not change q_m*)")
    _add_config(p)
    p.set_defaults(func=_cmd_equilibrium)


def _add_tune(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Register ``hil tune``: the default gains' design."""
    p = sub.add_parser("tune", help="design the default gains from the linearized closed loop")
    p.add_argument(
        "--separation",
        type=bounded(float, 0.0, 1e6, lo_open=True),
        default=10.0,
        help="min(D_c, K_c) >= separation * max(D_m, K_m); > 0 (10)",
    )
    p.add_argument(
        "--omega-phi",
        type=bounded(float, 0.0, 100.0, lo_open=True),
        default=1.0,
        help="pfl roll/pitch poles [rad/s], > 0 and <= 100 (1)",
    )
    p.add_argument(
        "--zeta-phi",
        type=bounded(float, 0.0, 10.0, lo_open=True),
        default=0.7,
        help="pfl roll/pitch damping ratio, > 0 and <= 10 (0.7)",
    )
    p.add_argument(
        "--evaluations",
        type=bounded(int, 1, 100_000),
        default=600,
        help="search budget, 1..100000 (600)",
    )
    p.add_argument(
        "--law",
        default="proposed",
        help="proposed: the paper's laws at the nominal model (default); robust: the robust "
        "law over the uncertainty set (see --relative, --absolute, --latency, --max-jitter)",
    )
    p.add_argument(
        "--max-jitter",
        type=bounded(float, 0.0, 1e6, lo_open=True),
        default=10.0,
        help="robust: bound on the RMS mass motion per mrad of IMU noise [mm] (10)",
    )
    add_box_options(p)
    p.add_argument(
        "--keep-output-gains",
        action="store_true",
        help="use the config's yaw/arm gains instead of the documented defaults",
    )
    _add_config(p)
    p.set_defaults(func=_cmd_tune)


def _make_out_dir(text: str) -> None:
    """Create ``--out`` (and its parents) before any work; one line when it cannot be."""
    try:
        Path(text).mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"--out {text[:80]!r}: {exc.strerror or exc}") from None


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``hil``; returns the exit status."""
    argv = sys.argv[1:] if argv is None else list(argv)
    command = _command_in(argv)
    try:
        parser = build_parser(command)
        args = parser.parse_args(argv)
        if getattr(args, "out", None) and not getattr(args, "out_is_file", False):
            _make_out_dir(str(args.out))
        status: int = args.func(args)
        return status
    except HilError as exc:
        print(f"hil: error: {exc}", file=sys.stderr)
        return 2
    except ModuleNotFoundError as exc:
        line = missing_extra(command, exc.name)
        if line is None:
            raise
        print(f"hil: error: {line}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("hil: interrupted", file=sys.stderr)
        return 130
