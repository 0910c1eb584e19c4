"""`hil plant`: the virtual plant process, configured from the same TOML as the daemon.

The command line of `sim_bridge.plant` (the MuJoCo plant itself). Light at import: `register`
and ``hil plant --help`` need none of the plant; MuJoCo and the drivers are imported when the
plant runs.
"""

from __future__ import annotations

import argparse
import signal
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING

from hil.errors import ConfigError, HilError, UsageError

if TYPE_CHECKING:
    from hil.config import Config
    from sim_bridge.faults import FaultEvent
    from sim_bridge.process import PlantProcess, PlantSettings


def plant_settings(
    cfg: Config,
    duration: float | None,
    log_path: Path | None,
    mode: str | None = None,
    faults: tuple[FaultEvent, ...] = (),
) -> PlantSettings:
    """The plant's settings from the configuration (sim_bridge knows nothing of `Config`)."""
    import numpy as np

    from drivers.realtime import RealtimeSettings
    from hil.desk.offline_imu import imu_error_model
    from sim_bridge.process import PlantSettings

    p, c = cfg.plant, cfg.can
    q0 = np.zeros(12)
    q0[0], q0[1] = p.initial_roll, p.initial_pitch
    chosen = mode or p.mode
    if chosen not in ("realtime", "lockstep"):
        raise UsageError(f"--mode must be realtime or lockstep, got {chosen!r}")
    return PlantSettings(
        params=cfg.plant_model,
        period=cfg.period,
        mode=chosen,  # type: ignore[arg-type]
        duration=duration,
        initial_q=tuple(float(v) for v in q0),
        can_interface=c.interface,
        can_channel=c.channel,
        can_bitrate=c.bitrate,
        can_fd=c.fd,
        can_options=dict(c.options),
        mavlink_url=p.mavlink_url,
        mavlink_signing_key=_signing_key(cfg),
        imu_rate_hz=p.imu_rate_hz,
        imu_message=p.imu_message,
        imu_errors=imu_error_model(p),
        feedback_rate_hz=p.feedback_rate_hz,
        heartbeat_rate_hz=p.heartbeat_rate_hz,
        command_timeout_s=p.command_timeout_s,
        controller_timeout_s=cfg.safety.node_heartbeat_timeout_s,
        lockstep_resend_s=p.lockstep_resend_s,
        joint_damping=p.joint_damping,
        log_path=log_path,
        log_decimation=p.log_decimation,
        faults=faults,
        fault_seed=p.imu_seed,
        realtime=RealtimeSettings.of(p),
    )


def plant_process(cfg: Config, settings: PlantSettings) -> PlantProcess:
    """The plant process of the configured drive profile: the DBC's drive nodes, or emulated
    CiA 402 drives (``can.profile = "cia402"``) on the EDS of ``[can.cia402]``.

    Raises
    ------
    sim_bridge.errors.PlantError
        The EDS cannot serve the drives (one line).
    """
    from sim_bridge.process import PlantProcess

    if cfg.can.profile != "cia402":
        return PlantProcess(settings)
    from hil.config import CIA402_DRIVES
    from sim_bridge.cia402_process import Cia402PlantProcess

    c = cfg.can.cia402
    ids = {name: getattr(c.node_ids, name) for name in CIA402_DRIVES}
    if c.eds:
        return Cia402PlantProcess(settings, ids, c.eds)
    return Cia402PlantProcess(settings, ids)


def _signing_key(cfg: Config) -> bytes | None:
    """The IMU's MAVLink signing key: the daemon's key file (`mavlink.signing_key_file`)."""
    from drivers.mavlink.errors import MavlinkError
    from drivers.mavlink.keys import load_signing_key

    path = cfg.mavlink.signing_key_file
    if not path:
        return None
    try:
        return load_signing_key(path)
    except MavlinkError as exc:
        raise ConfigError(f"mavlink: {exc}") from None


def _cmd_plant(args: argparse.Namespace) -> int:
    from hil.config import load_config
    from hil.daemon.logs import setup_logging
    from sim_bridge.errors import PlantError
    from sim_bridge.faults import load_fault_script

    cfg = load_config(args.config)
    setup_logging(cfg.logging.level)
    if args.duration is not None and not args.duration > 0:
        raise UsageError(f"--duration must be positive, got {args.duration}")
    out = Path(args.out) if args.out else None  # made by hil.cli.main
    try:
        faults = load_fault_script(args.faults) if args.faults else ()
    except PlantError as exc:
        raise UsageError(str(exc)) from None
    settings = plant_settings(
        cfg, args.duration, out / "plant_log.csv" if out else None, args.mode, faults
    )
    try:
        proc = plant_process(cfg, settings)
    except PlantError as exc:
        raise HilError(str(exc)) from None

    def handler(signum: int, frame: FrameType | None) -> None:
        del signum, frame
        proc.stop()

    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGINT, handler)
    try:
        proc.run()
    except PlantError as exc:
        raise HilError(str(exc)) from None
    return 0


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add ``hil plant``."""
    p = sub.add_parser("plant", help="the MuJoCo virtual plant playing the CAN drives and the IMU")
    p.add_argument("--config", metavar="FILE", help="TOML configuration (the daemon's)")
    p.add_argument("--mode", choices=("realtime", "lockstep"), help="overrides plant.mode")
    p.add_argument("--duration", type=float, help="stop after this many simulated seconds")
    p.add_argument("--out", metavar="DIR", help="write DIR/plant_log.csv (ground truth)")
    p.add_argument(
        "--faults", metavar="FILE", help="a fault script to inject (TOML, sim_bridge.faults)"
    )
    p.set_defaults(func=_cmd_plant)
