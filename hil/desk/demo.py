"""`hil demo`: the whole HIL chain on the paper's scenario, ending with its figure and summary.

The demo flies the robust law (the default of `hil run`) on a plant that is *not* the
controller's model (`DEMO_PLANT`: a heavier arm, lighter x mass, longer wire, a rail 5 mm higher)
with a noisy, slightly biased IMU (`DEMO_IMU`), and judges the run by the plant's truth: level
(per the IMU), the CoM under the pivot, the masses at the plant's **true** balancing point.

The virtual plant, the controller daemon, a telemetry viewer and a recorder run as separate
processes over the real protocols (CAN, MAVLink, zenoh). The bus is chosen by itself, and the
demo says which: ``socketcan`` on vcan0 when this machine has one, otherwise the desk's
``bench`` bus (`drivers.can.benchbus`) inside a private network namespace, otherwise
python-can's in-process ``virtual`` bus (plant and daemon then share one process). The verdict
is made from the plant's own ground truth (``plant_log.csv``); the viewer's lines are what a
subscriber sees over zenoh.

``--profile cia402`` runs the same chain on emulated CANopen CiA 402 drives, the daemon their
master (``[can] profile = "cia402"``, the defaults of ``[can.cia402]``); the DBC profile stays the
default.
"""

from __future__ import annotations

import argparse
import logging
import math
import shutil
import socket
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from hil.cli_args import MAX_DURATION_S, bounded, range_text

# light at import (`hil demo --help`): the plant, the controller, the figures and numpy are
# imported by the functions that use them
from hil.desk.chain import Bench, hil_command
from hil.desk.netns import netns_available
from hil.errors import HilError, UsageError

if TYPE_CHECKING:
    import numpy as np
    from numpy.typing import NDArray

    from description.state_log import RunTargets
    from hil.config import Config
    from hil.desk.analysis import Judgement, SettleLimits
    from hil.operator.figures import EventMark

    Vector = NDArray[np.float64]

log = logging.getLogger("hil.demo")

ZENOH_PORT = 7447
MAVLINK_PORT = 14550
DEMO_LAW = "robust"
#: The drive profiles (``[can] profile``): the project's DBC, the default, and CANopen CiA 402.
DBC_PROFILE = "pendulum-hil"
PROFILES = (DBC_PROFILE, "cia402")

#: How the demo's plant differs from the controller's model ([model.plant]).
DEMO_PLANT = {
    "arm_link_masses": [2.6, 2.6, 2.6, 2.6, 2.08, 2.08, 1.04],  # +4 %: 0.6 kg more arm
    "mass_x": 9.7,  # -3 %
    "wire_length": 10.2,  # +2 %
    "platform_mass": 10.3,  # +3 %
    "rail_height_x": 0.130,  # +5 mm
}
#: The demo's IMU errors ([plant]).
DEMO_IMU = {
    "imu_noise_rad": 5e-4,
    "imu_rate_noise_rad_s": 5e-4,
    "imu_bias_rad": [2e-4, -2e-4, 0.0],
}


@dataclass(frozen=True)
class BusChoice:
    """Which bus the demo runs on, and why."""

    interface: str
    channel: str
    private_netns: bool
    in_process: bool
    why: str


def vcan0_usable() -> bool:
    """True when a SocketCAN vcan0 exists here and opens."""
    if not Path("/sys/class/net/vcan0").exists():
        return False
    try:
        sock = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)  # type: ignore[attr-defined]
    except (OSError, AttributeError):
        return False
    sock.close()
    return True


def choose_bus(requested: str) -> BusChoice:
    """The bus for `requested` ("auto", "socketcan", "bench", "udp_multicast", "virtual")."""
    if requested in ("auto", "socketcan") and vcan0_usable():
        return BusChoice("socketcan", "vcan0", False, False, "vcan0 is present")
    if requested == "socketcan":
        raise UsageError("--bus socketcan: this machine has no usable vcan0")
    if requested in ("auto", "bench", "udp_multicast") and netns_available():
        interface = "udp_multicast" if requested == "udp_multicast" else "bench"
        why = f"no vcan0 here; {interface} inside a private network namespace"
        return BusChoice(interface, "239.74.163.2", True, False, why)
    if requested in ("bench", "udp_multicast"):
        raise UsageError(f"--bus {requested}: cannot make a private network namespace here")
    return BusChoice(
        "virtual",
        "hil-demo",
        False,
        True,
        "no vcan0 and no network namespace; python-can's in-process virtual bus",
    )


def free_port() -> int:
    """A free TCP/UDP port on 127.0.0.1 (for the host-network variants)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def demo_config(
    bus: BusChoice,
    mode: str,
    zenoh_port: int,
    mavlink_port: int,
    profile: str = DBC_PROFILE,
    initial: tuple[float, float] = (0.0, 0.0),
) -> str:
    """The TOML of the demo: the example defaults, with the demo's bus, ports, timing and drive
    profile (`profile`: the DBC's, or ``cia402``: emulated CiA 402 drives, the defaults of
    ``[can.cia402]``), and the platform's initial roll and pitch `initial` [rad]."""
    return "\n".join(
        [
            "# written by `hil demo`; every other key has its default (config/example.toml)",
            "[controller]",
            f'law = "{DEMO_LAW}"',
            f'timing = "{mode}"',
            "[model.plant]",
            *(f"{k} = {v!r}" for k, v in DEMO_PLANT.items()),
            "[can]",
            *([f'profile = "{profile}"'] if profile != DBC_PROFILE else []),
            f'interface = "{bus.interface}"',
            f'channel = "{bus.channel}"',
            "[mavlink]",
            f'url = "udpin:127.0.0.1:{mavlink_port}"',
            "[plant]",
            f'mode = "{mode}"',
            f'mavlink_url = "udpout:127.0.0.1:{mavlink_port}"',
            # one IMU message kind per period: lockstep runs are then bit-for-bit repeatable
            'imu_message = "quaternion"',
            *(
                [f"initial_roll = {initial[0]!r}", f"initial_pitch = {initial[1]!r}"]
                if any(initial)
                else []
            ),
            *(f"{k} = {v!r}" for k, v in DEMO_IMU.items()),
            "[telemetry]",
            f'listen = ["tcp/127.0.0.1:{zenoh_port}"]',
            "[identification]",
            "enabled = true  # the identified parameters in the telemetry",
            "",
        ]
    )


def _mode_marks(path: Path) -> list[EventMark]:
    """Where the law's arm-assisted swing damping began and ended, from the recording (none
    when it cannot be read: the figure is drawn without them)."""
    from hil.operator.figures import mode_marks
    from hil.operator.recording import read_recording
    from hil.telemetry.errors import TelemetryError

    try:
        return mode_marks(read_recording(path).states)
    except (OSError, TelemetryError):
        return []


def _true_limits(cfg: Config, targets: RunTargets) -> tuple[Vector, SettleLimits]:
    """The plant's true balancing point (2,) [m] and the limits the run is judged against."""
    from controller.dynamics import PlatformDynamics
    from controller.equilibrium import balancing_mass_position
    from hil.desk.analysis import SettleLimits, level_tilt
    from sim_bridge.plant import MujocoPlant

    true_qm = balancing_mass_position(
        PlatformDynamics(cfg.plant_model), targets.qr_des, targets.gamma_des
    )
    limits = SettleLimits(
        qm_star_true=true_qm,
        rail_travel=cfg.plant_model.rail_travel,
        actuator_limits=MujocoPlant(cfg.plant_model).actuator_limits(),
        level_tilt=level_tilt(cfg.plant.imu_bias_rad, targets.gamma_des),
    )
    return true_qm, limits


def _observed(j: Judgement, from_level: float, level: bool) -> str:
    """The verdict's one-line reading of the run's end.

    Parameters
    ----------
    j
        The settled judgement of the plant's truth.
    from_level
        The mean tilt's largest distance from level per the IMU [rad].
    level
        Whether `from_level` is within the settled tilt.
    """
    import numpy as np

    from hil.desk.analysis import SETTLED_TILT, SETTLED_XC

    return (
        f"{'level' if level else 'NOT level'} (mean tilt {from_level * 1e3:.2f} mrad from "
        f"level per the IMU, allowed {SETTLED_TILT * 1e3:.2f}), |x_c| "
        f"{j.final_xc * 1e3:.2f} mm (allowed {SETTLED_XC * 1e3:.0f}), masses within "
        f"{np.max(j.final_qm_err) * 1e3:.0f} mm of the true balancing point, arm "
        f"{j.final_qr_err * 1e3:.2f} mrad and yaw {j.final_gamma_err * 1e3:.2f} mrad off target"
    )


def _plant_sentence() -> str:
    """summary.md's line on how the plant and its IMU differ from the controller's model."""
    return (
        "The plant is not the controller's model (`[model.plant]`): "
        + ", ".join(f"{k} = {v}" for k, v in DEMO_PLANT.items())
        + "; the IMU has "
        + ", ".join(f"{k} = {v}" for k, v in DEMO_IMU.items())
        + "."
    )


def _quantity_rows(
    targets: RunTargets, true_qm: Vector, qm_mean: Vector, j: Judgement, limits: SettleLimits
) -> list[str]:
    """summary.md's table of the run's end, its header included.

    Parameters
    ----------
    targets
        The controller's targets (q_m* [m] on its own model).
    true_qm : (2,)
        The plant's true balancing point [m].
    qm_mean : (2,)
        The masses' mean position over the last ``STILL_WINDOW`` [m].
    j
        The settled judgement of the plant's truth.
    limits
        What `j` was judged against (the rail travel [m]).
    """
    import numpy as np

    settle = "never" if j.settling_time is None else f"{j.settling_time:.1f} s"
    return [
        "| quantity | value |",
        "|---|---|",
        f"| balancing point on the controller's model | [{targets.qm_star[0]:.4f}, "
        f"{targets.qm_star[1]:.4f}] m |",
        f"| the plant's true balancing point | [{true_qm[0]:.4f}, {true_qm[1]:.4f}] m |",
        f"| masses, mean of the last 10 s | [{qm_mean[0]:.4f}, {qm_mean[1]:.4f}] m |",
        f"| largest distance from the true (level) balancing point, last 10 s | "
        f"{np.max(j.final_qm_err) * 1e3:.1f} mm (an IMU bias b moves the balance by about "
        f"wire length x b / 0.22) |",
        f"| final tilt (last 10 s, true) | {np.max(j.final_tilt) * 1e3:.3f} mrad |",
        f"| final \\|x_c\\| | {j.final_xc * 1e3:.3f} mm |",
        f"| arm / yaw error | {j.final_qr_err * 1e3:.2f} / {j.final_gamma_err * 1e3:.2f} mrad |",
        f"| peak \\|q_m\\| | {np.max(j.qm_peak):.3f} m (end stop {limits.rail_travel:g} m) |",
        f"| settled (docs/control.md, the settled definition) from | {settle} |",
    ]


def _summarize(out: Path, cfg_path: Path, title: str, source: str) -> tuple[bool, str]:
    """Figure and summary.md from the plant's ground truth; returns (level, observed)."""
    import numpy as np

    from description.state_log import read_state_log
    from hil.config import load_config
    from hil.desk.analysis import SETTLED_TILT, STILL_WINDOW, judge
    from hil.desk.simulate import read_run_targets
    from hil.operator.figures import plot_run

    cfg = load_config(cfg_path)
    log_path = out / "plant_log.csv"
    state_log = read_state_log(log_path)
    targets = read_run_targets(out / "run.json")
    assert targets is not None, "run.json is written before the chain starts"
    true_qm, limits = _true_limits(cfg, targets)
    j = judge(state_log, targets, limits)
    shown = type(targets)(targets.gamma_des, targets.qr_des, true_qm)
    figure = plot_run(
        state_log,
        out / f"{DEMO_LAW}.png",
        f"HIL chain, law {DEMO_LAW} (plant's truth)",
        shown,
        marks=_mode_marks(out / "telemetry.mcap"),
    )
    last = state_log.t >= state_log.t[-1] - STILL_WINDOW
    qm_mean = np.array([state_log["qm_x"][last].mean(), state_log["qm_y"][last].mean()])
    tilt_mean = state_log.stack(["alpha", "beta"])[last].mean(axis=0)
    from_level = float(np.max(np.abs(tilt_mean - limits.level_tilt)))
    level = from_level < SETTLED_TILT
    # the verdict is the settled definition's (hil.desk.analysis): the run ends settled
    ok = j.settled and not j.unstable and not j.end_stop
    observed = _observed(j, from_level, level)
    lines = [
        f"# {title}",
        "",
        source,
        "",
        _plant_sentence(),
        "",
        *_quantity_rows(targets, true_qm, qm_mean, j, limits),
        "",
        f"Verdict: {'OK' if ok else 'NOT OK'}: {observed}.",
        "",
        f"![run]({figure.name})",
        "",
    ]
    (out / "summary.md").write_text("\n".join(lines), "utf-8")
    return ok, observed


def _write_targets(cfg_path: Path, out: Path) -> None:
    """run.json with the targets (q_m* solved on the controller's model), for the figure."""
    from hil.config import load_config
    from hil.daemon.factory import build_controller
    from hil.desk.simulate import write_run_info

    tg = build_controller(load_config(cfg_path)).targets
    write_run_info(
        out / "run.json",
        {
            "law": DEMO_LAW,
            "gamma_des": tg.gamma_des,
            "qr_des": tg.qr_des.tolist(),
            "qm_star": tg.qm_star.tolist(),
        },
    )


#: The recorder's readiness line (`hil record`: a sample came through its subscription).
RECORDER_READY = "record: recording "
#: Longest wait for a process's readiness line [s].
READY_S = 60.0


def _wait_ready(bench: Bench, name: str, line: str, state: str, timeout: float = READY_S) -> None:
    """Wait until process `name` of `bench` has printed `line` (`state` says what that means).

    Raises
    ------
    HilError
        The process exited, or did not print `line` within `timeout` seconds.
    """
    proc = bench.processes[name]
    deadline = time.monotonic() + timeout
    while line not in proc.log_text():
        if proc.popen.poll() is not None:
            raise HilError(
                f"the {name} exited with status {proc.popen.returncode}; see {proc.log_path}"
            )
        if time.monotonic() > deadline:
            raise HilError(f"the {name} was not {state} within {timeout:g} s; see {proc.log_path}")
        time.sleep(0.05)  # polling the process's log for its readiness line


def _wait_recorder_ready(bench: Bench, timeout: float = READY_S) -> None:
    """Wait until the recorder says it records (so it has the run from its first sample)."""
    _wait_ready(bench, "recorder", RECORDER_READY, "recording", timeout)


def _run_in_process(
    cfg_path: Path, out: Path, duration: float, before_plant: Callable[[], None]
) -> None:
    """Plant and daemon as threads of this process on python-can's virtual bus.

    `before_plant` is called once the daemon runs, before the plant takes its first step.
    """
    from hil.config import load_config
    from hil.daemon.service import ControllerService
    from hil.daemon.telemetry.publisher import TelemetryService
    from hil.desk.plant_cli import plant_settings
    from sim_bridge.process import PlantProcess

    cfg = load_config(cfg_path)
    plant = PlantProcess(plant_settings(cfg, duration, out / "plant_log.csv"))
    service = ControllerService(cfg, timing=cfg.controller.timing)
    service.telemetry = TelemetryService(cfg.telemetry, service.status, service.config_dict())
    daemon = threading.Thread(target=service.run, name="daemon")
    daemon.start()
    try:
        before_plant()
        plant.run()
    finally:
        service.stop()
        daemon.join(timeout=10)


#: The plant's readiness line (`hil plant`): its drives answer the master from here on.
PLANT_READY = "plant running"


def _wait_plant_ready(bench: Bench, timeout: float = READY_S) -> None:
    """Wait until the plant runs (CiA 402: its drives then answer the master's start-up)."""
    _wait_ready(bench, "plant", PLANT_READY, "running", timeout)


def run_demo(
    out_dir: str | Path,
    duration: float,
    mode: str,
    bus_request: str,
    profile: str = DBC_PROFILE,
    initial: tuple[float, float] = (0.0, 0.0),
) -> int:
    """Run the demo into `out_dir`; returns 0 when the plant's truth shows convergence.

    `initial` is the platform's initial roll and pitch [rad] (a swing to damp; the figure
    marks where the law's arm-assisted swing damping began and ended).

    `profile` is the drives' protocol (`PROFILES`): the DBC's, or ``cia402``, emulated CANopen
    CiA 402 drives with the daemon as their master. On ``cia402`` the plant starts first (the
    daemon's start-up configures its drives before the loop), then the daemon, the recorder
    and the viewer; python-can's in-process ``virtual`` bus is not offered there.
    """
    if profile not in PROFILES:
        raise UsageError(f"--profile must be one of {', '.join(PROFILES)}, got {profile!r}")
    cia402 = profile == "cia402"
    out = Path(out_dir)
    _clear_outputs(out)
    bus = choose_bus(bus_request)
    if cia402 and bus.in_process:
        raise UsageError(
            "--profile cia402 needs a bus between processes: a vcan0, or a private network "
            f"namespace for the bench bus (here: {bus.why})"
        )
    out.mkdir(parents=True, exist_ok=True)
    cfg_path, endpoint = _write_demo_config(out, bus, mode, profile, initial)
    print(f"demo: bus {bus.interface}:{bus.channel} ({bus.why})")
    drives = (
        "emulated CANopen CiA 402 drives, the daemon their master"
        if cia402
        else "the project's DBC drive nodes"
    )
    print(
        f"demo: {mode}, {duration:g} s of the paper's scenario (law {DEMO_LAW}, on a plant that "
        f"is not the model, noisy IMU, {drives}), output in {out}"
    )
    started = time.monotonic()
    wall_limit = duration * (3.0 if mode == "lockstep" else 1.5) + 60.0
    _run_chain(out, cfg_path, endpoint, bus, duration, wall_limit, cia402)
    wall = time.monotonic() - started
    title = "HIL demo: the paper's scenario through the whole chain" + (
        " on CiA 402 drives" if cia402 else ""
    )
    source = (
        f"Plant's ground truth (plant_log.csv), {duration:g} s simulated in {wall:.0f} s of wall "
        f"time, {mode}, bus {bus.interface}:{bus.channel} ({bus.why}), drive profile "
        f"{profile} ({drives}); telemetry recorded by a separate subscriber in telemetry.mcap "
        "/ telemetry.csv."
    )
    matches, observed = _summarize(out, cfg_path, title, source)
    print(f"demo: law {DEMO_LAW} {'settled' if matches else 'DID NOT settle'}: {observed}")
    print(
        f"demo: wrote {out / (DEMO_LAW + '.png')}, {out / 'summary.md'}, {out / 'telemetry.mcap'}"
    )
    return 0 if matches else 1


def _clear_outputs(out: Path) -> None:
    """Remove a previous run's outputs from `out`, so none of them is taken for this run's."""
    if out.exists():
        for name in ("plant_log.csv", "summary.md", f"{DEMO_LAW}.png", "telemetry.mcap"):
            (out / name).unlink(missing_ok=True)


def _write_demo_config(
    out: Path, bus: BusChoice, mode: str, profile: str, initial: tuple[float, float]
) -> tuple[Path, str]:
    """Write ``demo.toml`` (validated) and ``run.json``; returns the config and zenoh endpoint.

    Parameters
    ----------
    out
        The output folder (made).
    bus
        The chosen CAN bus; in a private network namespace the ports are the fixed ones.
    mode
        The plant's timing: ``lockstep`` or ``realtime``.
    profile
        The drives' protocol (`PROFILES`).
    initial
        The platform's initial roll and pitch [rad].
    """
    from hil.config import load_config

    in_ns = bus.private_netns
    zenoh_port = ZENOH_PORT if in_ns else free_port()
    mavlink_port = MAVLINK_PORT if in_ns else free_port()
    cfg_path = out / "demo.toml"
    cfg_path.write_text(
        demo_config(bus, mode, zenoh_port, mavlink_port, profile, initial), encoding="utf-8"
    )
    load_config(cfg_path)  # validate before starting anything
    _write_targets(cfg_path, out)
    return cfg_path, f"tcp/127.0.0.1:{zenoh_port}"


def _attach_command(bench: Bench, endpoint: str) -> str:
    """The shell line that watches the run's telemetry at `endpoint` from another terminal."""
    hil_exe = Path(sys.executable).with_name("hil")
    tool = str(hil_exe) if hil_exe.exists() else (shutil.which("hil") or "hil")
    attach = f"{tool} telemetry --connect {endpoint}"
    if bench.netns is not None:
        attach = f"nsenter --net=/proc/{bench.netns.pid}/ns/net {attach}"
    return attach


def _run_chain(
    out: Path,
    cfg_path: Path,
    endpoint: str,
    bus: BusChoice,
    duration: float,
    wall_limit: float,
    cia402: bool,
) -> None:
    """Run plant, daemon, recorder and viewer on `bus` until the plant's run ends.

    Parameters
    ----------
    out
        The output folder (logs, ``plant_log.csv``, the recording).
    cfg_path
        The demo's configuration.
    endpoint
        The daemon's zenoh endpoint.
    bus
        The chosen CAN bus.
    duration
        Simulated time of the run [s].
    wall_limit
        Longest wall-clock wait for the plant's run to end [s].
    cia402
        Whether the drives are CiA 402's (the plant then starts first).

    Raises
    ------
    HilError
        A process of the chain failed, or the run did not end within `wall_limit`.
    """
    plant_cmd = hil_command(
        "plant", "--config", str(cfg_path), "--duration", str(duration), "--out", str(out)
    )
    with Bench(out, private_netns=bus.private_netns) as bench:
        attach = _attach_command(bench, endpoint)
        recorder = hil_command(
            "record",
            "--connect",
            endpoint,
            "--out",
            str(out / "telemetry.mcap"),
            "--csv",
            str(out / "telemetry.csv"),
        )
        viewer = hil_command("telemetry", "--connect", endpoint, "--timeout", "30")
        worker = _start_recorded(bench, bus, cia402, cfg_path, out, duration, plant_cmd, recorder)
        print(f"demo: telemetry on {endpoint}; to watch it from another terminal: {attach}")
        print(
            "demo: the live 3D view and plots: "
            + attach.replace(" telemetry ", " foxglove ", 1)
            + ", then Foxglove > Open connection > ws://127.0.0.1:8765 with the layout "
            "docs/foxglove/layout.json"
            + (" (the port is the namespace's own loopback)" if bench.netns is not None else "")
        )
        bench.start("viewer", viewer, echo=True)
        if not bus.in_process and not cia402:
            bench.start("plant", plant_cmd)
        _wait_chain(bench, worker, wall_limit, out)
        time.sleep(0.5)  # let the last telemetry reach the recorder
        for name in ("recorder", "viewer"):
            bench.terminate(name)


def _start_recorded(
    bench: Bench,
    bus: BusChoice,
    cia402: bool,
    cfg_path: Path,
    out: Path,
    duration: float,
    plant_cmd: list[str],
    recorder: list[str],
) -> threading.Thread | None:
    """Start the daemon and the recorder (and on CiA 402 the plant, first) of the chain.

    On the in-process bus plant and daemon run in a thread of this process, returned (None
    otherwise); `duration` is their simulated time [s].
    """
    # The recorder is subscribed and routed before the plant takes its first step: in
    # lockstep the plant drives time, so the recording then holds the whole run (its
    # first state and every lifecycle event). On CiA 402 the plant comes first (the
    # daemon's start-up needs its drives on the bus) and steps at the daemon's first
    # SYNC: the recording starts when the recorder is routed, a moment into the run; the
    # lifecycle events come with their history, and the verdict is the plant's truth.
    if bus.in_process:
        bench.start("recorder", recorder)
        worker = threading.Thread(
            target=_run_in_process,
            args=(cfg_path, out, duration, lambda: _wait_recorder_ready(bench)),
            name="chain",
        )
        worker.start()
        return worker
    if cia402:
        bench.start("plant", plant_cmd)
        _wait_plant_ready(bench)
    bench.start("daemon", hil_command("run", "--config", str(cfg_path)))
    bench.start("recorder", recorder)
    _wait_recorder_ready(bench)
    return None


def _wait_chain(
    bench: Bench, worker: threading.Thread | None, wall_limit: float, out: Path
) -> None:
    """Wait for the chain's run to end: the in-process `worker`, else the plant, then the daemon.

    Raises
    ------
    HilError
        The run did not end within `wall_limit` [s], or the plant or the daemon failed.
    """
    if worker is not None:
        worker.join(timeout=wall_limit)
        if worker.is_alive():
            raise HilError("the in-process chain did not finish in time")
        return
    rc = bench.wait("plant", timeout=wall_limit)
    if rc is None:
        raise HilError(
            f"the plant did not finish within {wall_limit:.0f} s; see {out / 'plant.log'}"
        )
    if rc != 0:
        raise HilError(f"the plant exited with status {rc}; see {out / 'plant.log'}")
    daemon_rc = bench.terminate("daemon")
    if daemon_rc != 0:
        raise HilError(f"the daemon exited with status {daemon_rc}; see {out / 'daemon.log'}")


def _cmd_demo(args: argparse.Namespace) -> int:
    from hil.daemon.logs import setup_logging

    setup_logging("warning")
    if not (args.duration > 0 and math.isfinite(args.duration)):
        raise UsageError(f"--duration must be positive, got {args.duration}")
    from hil.desk.run_args import initial_tilt

    initial = initial_tilt(args)
    return run_demo(args.out, args.duration, args.mode, args.bus, args.profile, initial)


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add ``hil demo``."""
    p = sub.add_parser("demo", help="the whole HIL chain on the paper's scenario (make demo)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument(
        "--duration",
        type=bounded(float, 0.0, MAX_DURATION_S, lo_open=True),
        default=120.0,
        help=f"simulated seconds, {range_text(0.0, MAX_DURATION_S, True)} (120)",
    )
    p.add_argument(
        "--mode",
        choices=("realtime", "lockstep"),
        default="lockstep",
        help="plant timing: lockstep (deterministic, the default) or realtime",
    )
    p.add_argument(
        "--bus",
        choices=("auto", "socketcan", "bench", "udp_multicast", "virtual"),
        default="auto",
        help="CAN bus (auto: vcan0, else the bench bus in a netns, else virtual)",
    )
    p.add_argument(
        "--profile",
        choices=PROFILES,
        default=DBC_PROFILE,
        help="the drives' protocol ([can] profile): the project's DBC (the default) or "
        "cia402, emulated CANopen CiA 402 drives with the daemon as their master",
    )
    p.add_argument("--initial-roll", default="0", help="initial roll, e.g. 0.05 or pi/60 [rad]")
    p.add_argument("--initial-pitch", default="0", help="initial pitch [rad]")
    p.set_defaults(func=_cmd_demo)
