"""The scene's forward kinematics (numpy) against the controller's pinocchio model and MuJoCo."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest

from description.mjcf import build_mjcf
from description.params import SystemParams
from hil.config import Config, as_dict
from hil.operator.scene import (
    STATE_COLOURS,
    Box,
    Geometry,
    Line,
    SceneBuilder,
    params_from_config,
    quaternion,
)
from hil.telemetry.messages import SCHEMA_VERSION, State


def _random_q(rng: np.random.Generator, params: SystemParams) -> np.ndarray:
    q = np.zeros(12)
    q[0:2] = rng.uniform(-0.3, 0.3, 2)
    q[2] = rng.uniform(-math.pi, math.pi)
    q[3:5] = rng.uniform(-params.rail_travel, params.rail_travel, 2)
    q[5:] = rng.uniform(-1.5, 1.5, 7)
    return q


@pytest.mark.parametrize(
    "params",
    [
        SystemParams(),
        SystemParams(wire_length=8.7, rail_height_x=0.2, arm_segments=(0.3, 0.5, 0.35, 0.1)),
    ],
)
def test_the_com_equals_the_controllers_model(params: SystemParams) -> None:
    from controller.dynamics import PlatformDynamics

    dyn = PlatformDynamics(params)
    geo = Geometry(params)
    rng = np.random.default_rng(3)
    worst = 0.0
    for _ in range(50):
        q = _random_q(rng, params)
        worst = max(worst, float(np.abs(geo.kinematics(q).com - dyn.com(q)).max()))
    assert worst < 1e-12


def test_bodies_and_flange_equal_mujocos() -> None:
    mujoco = pytest.importorskip("mujoco")
    params = SystemParams()
    model = mujoco.MjModel.from_xml_string(build_mjcf(params))
    data = mujoco.MjData(model)
    geo = Geometry(params)
    rng = np.random.default_rng(5)
    for _ in range(20):
        q = _random_q(rng, params)
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        kin = geo.kinematics(q)
        for i in range(7):
            body = model.body(f"arm_link{i + 1}").id
            assert np.allclose(kin.joints[i], data.xpos[body], atol=1e-12)
            assert np.allclose(kin.arm[i].rotation, data.xmat[body].reshape(3, 3), atol=1e-12)
        assert np.allclose(kin.joints[7], data.site("flange").xpos, atol=1e-12)
        assert np.allclose(kin.centre, data.site("platform_centre").xpos, atol=1e-12)
        assert np.allclose(kin.mass_x, data.xpos[model.body("mass_x").id], atol=1e-12)
        assert np.allclose(kin.mass_y, data.xpos[model.body("mass_y").id], atol=1e-12)


def test_quaternion_round_trips_rotations() -> None:
    rng = np.random.default_rng(1)
    for _ in range(200):
        a, b, c = rng.uniform(-math.pi, math.pi, 3)
        ca, sa, cb, sb, cc, sc = (
            math.cos(a),
            math.sin(a),
            math.cos(b),
            math.sin(b),
            math.cos(c),
            math.sin(c),
        )
        r = (
            np.array([[1, 0, 0], [0, ca, -sa], [0, sa, ca]])
            @ np.array([[cb, 0, sb], [0, 1, 0], [-sb, 0, cb]])
            @ np.array([[cc, -sc, 0], [sc, cc, 0], [0, 0, 1]])
        )
        x, y, z, w = quaternion(r)
        back = np.array(
            [
                [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
            ]
        )
        assert np.abs(back - r).max() < 1e-12


def state_at(t: float, q: np.ndarray, state: str = "running", seq: int = 0) -> State:
    return State(
        version=SCHEMA_VERSION,
        platform="platform1",
        seq=seq,
        wall_time=1.7e9 + t,
        t=t,
        cycle=int(t * 200),
        state=state,
        law="robust",
        q=[float(v) for v in q],
        qdot=[0.0] * 12,
        xc=[0.003, -0.002],
        xc_dot=[0.0, 0.0],
        phi=[float(q[0]), float(q[1])],
        phi_dot=[0.0, 0.0],
        gamma_des=0.0,
        qr_des=[0.0] * 7,
        qm_star=[-0.42, 0.43],
        y_ddot_ref=[0.0] * 10,
        u=[0.0] * 10,
        faults=[],
    )


def test_the_scene_follows_the_config_model_and_the_state() -> None:
    cfg = as_dict(Config())
    cfg["model"]["wire_length"] = 7.5
    cfg["model"]["plant"] = {"wire_length": 9.0}  # the plant's truth is not what is drawn
    params = params_from_config(cfg)
    assert params.wire_length == 7.5
    builder = SceneBuilder(params)
    q = np.zeros(12)
    q[3], q[4] = 0.3, -0.2
    scene = builder.build(state_at(1.0, q))
    platform = scene.entities["platform"][0]
    assert isinstance(platform, Box)
    assert np.allclose(platform.centre, [0, 0, -7.5])
    assert platform.colour == STATE_COLOURS["running"]
    mx, my = scene.entities["masses"]
    assert isinstance(mx, Box) and isinstance(my, Box)
    assert np.allclose(mx.centre, [0.3, 0, -7.5 + params.rail_height_x])
    assert np.allclose(my.centre, [0, -0.2, -7.5 + params.rail_height_y])
    bx = scene.entities["balance"][0]
    assert isinstance(bx, Box) and np.allclose(bx.centre, [-0.42, 0, -7.5 + params.rail_height_x])
    wire = scene.entities["wire"][0]
    assert isinstance(wire, Line) and np.allclose(wire.points[0], 0.0)
    assert np.allclose(scene.com[:2], [0.003, -0.002])
    held = builder.build(state_at(1.1, q), "fault")
    assert held.entities["platform"][0].colour == STATE_COLOURS["fault"]
    # the law's own balancing point, when published, is the one drawn (the model's is off)
    est = msgspec.structs.replace(state_at(1.2, q), law_balancing_point=[-0.458, 0.444])
    bx, by = builder.build(est).entities["balance"][0:2]
    assert isinstance(bx, Box) and np.allclose(bx.centre[0], -0.458)
    assert isinstance(by, Box) and np.allclose(by.centre[1], 0.444)


def test_the_com_trace_is_decimated_bounded_and_restarts_when_time_goes_back() -> None:
    builder = SceneBuilder(SystemParams(), trace_step_s=0.25, trace_span_s=5.0)
    q = np.zeros(12)
    for k in range(400):  # 20 s at 20 Hz
        builder.build(state_at(k * 0.05, q))
    trace = builder.build(state_at(20.0, q)).entities["com_trace"][0]
    assert isinstance(trace, Line) and len(trace.points) == 20
    builder.build(state_at(0.0, q))
    assert len(builder.trace) == 1
