"""`hil demo` end to end: the command a user runs first, with its real processes, read back from
the summary it writes.

A short lockstep run (45 s simulated, the robust law on the demo's imperfect plant and noisy IMU,
the bus the demo picks itself), on the DBC profile and on emulated CiA 402 drives (``--profile
cia402``): plant, daemon, viewer and recorder start as the demo starts them, and the test waits
for the demo's own exit. The bounds, the same for both profiles, are about twice the figures
measured (printed with ``pytest -s``).
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import numpy as np
import pytest

from controller.dynamics import PlatformDynamics
from controller.equilibrium import balancing_mass_position
from hil.config import load_config
from hil.daemon.factory import build_controller
from hil.desk.chain import hil_command

pytestmark = [pytest.mark.e2e, pytest.mark.usefixtures("netns_ok")]

#: Simulated seconds of the run: the demo's plant has settled by then (its verdict is OK).
DURATION_S = 30.0


def _row(summary: str, name: str) -> str:
    """The value cell of the summary table's row that starts with `name`."""
    m = re.search(rf"(?m)^\| {re.escape(name)}[^|]* \| (.*) \|$", summary)
    assert m, f"no row {name!r} in summary.md:\n{summary}"
    return m.group(1)


def _numbers(cell: str) -> list[float]:
    return [float(x) for x in re.findall(r"-?\d+\.\d+", cell)]


def _run_demo(out: Path, *extra: str) -> str:
    """`hil demo` for DURATION_S into `out`, its output (it must exit 0 and say it settled)."""
    done = subprocess.run(
        hil_command("demo", "--out", str(out), "--duration", f"{DURATION_S:g}", *extra),
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    said = done.stdout + done.stderr
    print(said[-1500:])
    assert done.returncode == 0, said[-3000:]
    assert "demo: law robust settled" in said
    assert re.search(r"demo: bus (bench|socketcan):", said), said[:500]  # a bus of its own
    return said


def _check_summary(out: Path, label: str) -> dict[str, float]:
    """The summary's verdict and figures, checked against the bounds; the figures."""
    summary = (out / "summary.md").read_text()
    assert "Verdict: OK" in summary
    for name in ("robust.png", "telemetry.mcap", "plant_log.csv", "demo.toml"):
        assert (out / name).stat().st_size > 0, name
    # the balancing point it reports is the plant's own, not the model's
    cfg = load_config(out / "demo.toml")
    model_qm = _numbers(_row(summary, "balancing point on the controller's model"))
    true_qm = _numbers(_row(summary, "the plant's true balancing point"))
    tg = build_controller(cfg).targets
    expected = balancing_mass_position(PlatformDynamics(cfg.plant_model), tg.qr_des, tg.gamma_des)
    assert np.allclose(true_qm, expected, atol=1e-4)
    assert 0.01 < float(np.max(np.abs(np.subtract(true_qm, model_qm)))) < 0.1  # 31 mm apart
    tilt = _numbers(_row(summary, "final tilt"))[0]
    xc = _numbers(_row(summary, "final \\|x_c\\|"))[0]
    qm_err = _numbers(_row(summary, "largest distance from the true"))[0]
    arm, yaw = _numbers(_row(summary, "arm / yaw error"))
    peak = _numbers(_row(summary, "peak \\|q_m\\|"))[0]
    settled = _numbers(_row(summary, "settled"))[0]
    print(
        f"demo {label} {DURATION_S:g} s: tilt {tilt} mrad, |x_c| {xc} mm, masses {qm_err} mm "
        f"from the true balancing point, arm {arm} / yaw {yaw} mrad, peak |q_m| {peak} m, "
        f"settled from {settled} s"
    )
    # measured (DBC): tilt 0.47 mrad, |x_c| 1.13 mm, masses 19.8 mm, arm 2.14 and yaw 1.43
    # mrad, peak |q_m| 0.533 m
    assert tilt < 1.0 and xc < 3.0 and qm_err < 40.0
    assert settled <= 30.0  # the settled definition's time: 20.4 s offline on this plant
    assert arm < 4.5 and yaw < 3.0 and peak < 0.7
    return {"settled": settled, "tilt": tilt, "xc": xc, "qm_err": qm_err}


def test_the_demo_converges_on_its_imperfect_plant_and_says_so(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    _run_demo(out)
    _check_summary(out, "dbc")


@pytest.mark.long
def test_the_demo_on_cia402_drives_settles_like_the_dbc_profile(tmp_path: Path) -> None:
    """`hil demo --profile cia402`: the same run on emulated CANopen CiA 402 drives, the daemon
    their master, judged with the same bounds as the DBC profile's demo."""
    out = tmp_path / "demo"
    said = _run_demo(out, "--profile", "cia402")
    assert "emulated CANopen CiA 402 drives" in said
    assert load_config(out / "demo.toml").can.profile == "cia402"
    assert "CiA 402 drives started: yaw, mass_x, mass_y" in (out / "daemon.log").read_text()
    assert "drive profile cia402" in (out / "summary.md").read_text()
    _check_summary(out, "cia402")
