"""`hil campaign`: seeded draws within the bounds, the report, and the same rows on Dask."""

from __future__ import annotations

import csv
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from hil.cli import main
from hil.config import load_config
from hil.desk.campaign import run_campaign
from hil.desk.campaign_bounds import CampaignBounds, bounds_from_mapping, draw_plant, run_config
from hil.desk.campaign_run import COLUMNS, run_one
from hil.desk.simulate import Scenario
from sim_bridge.plant import MujocoPlant

CFG = load_config(None)
LAW = CFG.controller.law
SHORT = Scenario(duration=1.0, gamma_des=0.0, qr_des=CFG.controller.qr_des)


def test_default_bounds_are_the_project_campaign() -> None:
    b = CampaignBounds()
    for key in ("arm_link_masses", "mass_x", "mass_y", "platform_mass", "wire_length"):
        assert getattr(b, key) == (0.9, 1.1)
    for key in ("rail_height_x", "rail_height_y", "arm_mount_depth"):
        assert getattr(b, key) == (-0.01, 0.01)
    assert b.imu_noise_rad == (0.0, 1e-3)
    assert b.imu_bias_rad == (-2e-3, 2e-3)
    assert b.imu_latency_s == (0.0, 0.02)


def test_a_run_is_reproducible_from_seed_and_index_alone() -> None:
    b = CampaignBounds()
    assert draw_plant(b, 5, 3) == draw_plant(b, 5, 3)
    assert draw_plant(b, 5, 3).values != draw_plant(b, 5, 4).values
    assert draw_plant(b, 5, 3).values != draw_plant(b, 6, 3).values
    # narrowing one bound leaves every other draw as it was; a zero-width range fixes a value
    narrow = replace(b, mass_x=(1.05, 1.05))
    a, n = draw_plant(b, 5, 3), draw_plant(narrow, 5, 3)
    assert n.values["mass_x"] == (1.05,)
    assert {k: v for k, v in a.values.items() if k != "mass_x"} == {
        k: v for k, v in n.values.items() if k != "mass_x"
    }
    assert a.imu_seed == n.imu_seed


def test_draws_stay_within_bounds_and_reach_the_plant_only() -> None:
    b = CampaignBounds()
    base = CFG.plant_model
    for i in range(40):
        cfg = run_config(CFG, draw_plant(b, 1, i))
        m, p = cfg.plant_model, cfg.plant
        assert cfg.model == CFG.model  # the controller's model is untouched
        ratios = np.array(m.arm_link_masses) / np.array(base.arm_link_masses)
        assert np.all((ratios >= 0.9) & (ratios <= 1.1))
        for key in ("mass_x", "mass_y", "platform_mass", "wire_length"):
            assert 0.9 <= getattr(m, key) / getattr(base, key) <= 1.1
        for key in ("rail_height_x", "rail_height_y", "arm_mount_depth"):
            assert abs(getattr(m, key) - getattr(base, key)) <= 0.01
        assert 0.0 <= p.imu_noise_rad <= 1e-3 and 0.0 <= p.imu_latency_s <= 0.02
        assert max(abs(v) for v in p.imu_bias_rad) <= 2e-3
        MujocoPlant(m)  # compiles (a wrist-disc inertia at e.g. 1.8199 kg once did not)


def test_a_run_row_has_its_parameters_and_results() -> None:
    row = run_one(CFG, LAW, SHORT, CampaignBounds(), 1, 2)
    assert tuple(row) == COLUMNS
    assert row["index"] == 2 and row["error"] == ""
    cfg = run_config(CFG, draw_plant(CampaignBounds(), 1, 2))
    assert row["wire_length"] == cfg.plant_model.wire_length
    assert row["imu_bias_roll"] == cfg.plant.imu_bias_rad[0]
    assert row["settled"] is False and row["settling_time"] is None  # 1 s < the 10 s window
    assert row["unstable"] is False
    assert 0.3 < row["qm_star_true_x"] ** 2 + row["qm_star_true_y"] ** 2 < 0.5  # ~ +-0.43 m


def _hil(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    status = main(args)
    out = capsys.readouterr()
    return status, out.out, out.err


@pytest.mark.parametrize(
    ("table", "fragment"),
    [
        ("mass_z = [0.9, 1.1]", "campaign.mass_z: unknown key"),
        ("mass_x = [1.1, 0.9]", "campaign.mass_x: lo 1.1 is above hi 0.9"),
        ("mass_x = 0.1", "campaign.mass_x must be a range [lo, hi]"),
        ("mass_x = [0.0, 1.1]", "campaign.mass_x is a factor and must be positive"),
        ("imu_noise_rad = [-1e-3, 1e-3]", "campaign.imu_noise_rad must be >= 0"),
        ("arm_mount_depth = [-0.1, 0.0]", "at their lower ends, model.arm_mount_depth"),
    ],
)
def test_bad_bounds_are_one_line_errors(
    table: str, fragment: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "bounds.toml"
    path.write_text(f"[campaign]\n{table}\n")
    status, _, err = _hil(["campaign", "--bounds", str(path), "--out", str(tmp_path)], capsys)
    assert status == 2
    assert err.count("\n") == 1 and err.startswith("hil: error: ") and fragment in err


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        (["--runs", "0"], "argument --runs: must be 1..100000, got 0"),
        (["--runs", "1000000000"], "argument --runs: must be 1..100000, got 1000000000"),
        (["--runs", "2.5"], "argument --runs: '2.5' is not a whole number (1..100000)"),
        (["--seed", "-1"], "argument --seed: must be 0..4294967295, got -1"),
        (["--seed", "4294967296"], "argument --seed: must be 0..4294967295, got 4294967296"),
        (["--workers", "0"], "argument --workers: must be 1..1024, got 0"),
        (["--duration", "-2"], "argument --duration: must be > 0 and <= 3600, got -2"),
        (["--duration", "nan"], "argument --duration: must be > 0 and <= 3600, got nan"),
        (["--settle-by", "0"], "argument --settle-by: must be > 0 and <= 3600, got 0"),
        (["--law", "lqr"], "unknown law 'lqr'"),
        (["--dask", "localhost"], "--dask wants a scheduler address"),
        (["--initial-roll", "0.7"], "--initial-roll = 0.7 rad"),
    ],
)
def test_bad_arguments_are_one_line_errors(
    args: list[str], fragment: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    status, _, err = _hil(["campaign", *args, "--out", str(tmp_path)], capsys)
    assert status == 2
    assert err.count("\n") == 1 and fragment in err


def test_bounds_from_a_table() -> None:
    b = bounds_from_mapping({"wire_length": [0.95, 1.05], "imu_latency_s": [0, 0]})
    assert b.wire_length == (0.95, 1.05) and b.imu_latency_s == (0.0, 0.0)
    assert b.mass_x == (0.9, 1.1)


def _read_csv(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.mark.timeout(240)
def test_campaign_writes_its_report(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # three perturbed plants with noisy, biased IMUs, 60 s each: every one settles (at 43.7 s,
    # 48.5 s and below, by the settled definition), none unstable, no end stop
    args = ["campaign", "--runs", "3", "--duration", "60", "--workers", "2", "--seed", "4"]
    status, out, err = _hil([*args, "--out", str(tmp_path)], capsys)
    assert status == 0, err
    assert "campaign " in err and "3.0/3.0 runs" in err  # the progress bar is on stderr
    assert "settled within 60 s: 3/3 (100.0 %); unstable 0; failed 0; end-stop contacts 0" in out
    rows = _read_csv(tmp_path / "campaign.csv")
    assert [r["index"] for r in rows] == ["0", "1", "2"]
    assert max(float(r["settling_time"]) for r in rows) < 55.0
    direct = run_one(CFG, LAW, replace(SHORT, duration=60.0), CampaignBounds(), 4, 1)
    assert float(rows[1]["mass_x"]) == direct["mass_x"]
    assert float(rows[1]["final_tilt"]) == direct["final_tilt"]
    md = (tmp_path / "campaign.md").read_text()
    assert "| runs | 3 |" in md and "| unstable | 0 |" in md
    assert "hil campaign --runs 3 --duration 60 --seed 4" in md
    assert (tmp_path / "campaign.png").stat().st_size > 10_000
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "campaign.csv",
        "campaign.md",
        "campaign.png",
    ]  # no per-run logs or figures


@pytest.mark.timeout(180)
def test_dask_cluster_gives_the_process_pool_rows(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    distributed = pytest.importorskip("distributed")
    psutil = pytest.importorskip("psutil")
    scenario = replace(SHORT, duration=2.0, initial_roll=0.01)
    pool = run_campaign(CFG, LAW, scenario, CampaignBounds(), runs=3, seed=9, workers=2)
    assert pool.engine == "process pool of 2 workers"
    with distributed.LocalCluster(
        n_workers=1,
        threads_per_worker=2,
        processes=False,
        protocol="tcp",
        host="127.0.0.1",
        dashboard_address=None,
    ) as cluster:
        address = cluster.scheduler_address
        assert address.startswith("tcp://127.0.0.1:")
        listening = [
            c.laddr.ip
            for c in psutil.Process().net_connections(kind="inet")
            if c.status == psutil.CONN_LISTEN
        ]
        assert listening and all(ip == "127.0.0.1" for ip in listening), listening
        on_dask = run_campaign(CFG, LAW, scenario, CampaignBounds(), runs=3, seed=9, dask=address)
        status, _, err = _hil(
            [
                "campaign",
                "--runs",
                "3",
                "--duration",
                "2",
                "--initial-roll",
                "0.01",
                "--seed",
                "9",
                "--dask",
                address,
                "--out",
                str(tmp_path),
            ],
            capsys,
        )
    assert status == 0, err
    assert on_dask.rows == pool.rows
    assert [r["index"] for r in on_dask.rows] == [0, 1, 2]
    csv_rows = _read_csv(tmp_path / "campaign.csv")
    assert [float(r["final_tilt"]) for r in csv_rows] == [r["final_tilt"] for r in pool.rows]
    assert "Dask scheduler tcp://127.0.0.1:" in (tmp_path / "campaign.md").read_text()


def test_an_unreachable_scheduler_is_an_error() -> None:
    pytest.importorskip("distributed")
    import socket

    from hil.errors import HilError

    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    address = f"tcp://127.0.0.1:{port}"
    with pytest.raises(HilError, match=f"cannot reach the Dask scheduler at {address}"):
        run_campaign(CFG, LAW, SHORT, CampaignBounds(), 1, 1, dask=address, dask_timeout=0.5)
