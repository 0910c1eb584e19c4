"""The virtual drives: holding brakes (when, how well, what releases them) and heartbeat grid."""

from __future__ import annotations

import mujoco
import numpy as np

from controller.dynamics import PlatformDynamics
from controller.hold import GravityHold
from description.params import SystemParams
from drivers.can.frames import EstopAction, EstopReason, Node, NodeState
from drivers.can.message import to_messages
from drivers.can.protocol import CanProtocol
from sim_bridge.drive_nodes import DriveNodes
from sim_bridge.plant import MujocoPlant

Q0 = np.array([0.05, 0.0, 0.0, 0.3, -0.3, np.pi / 4, np.pi / 2, 0, 0, 0, 0, 0])


def test_an_engaged_brake_holds_arm_and_masses_against_gravity() -> None:
    p = MujocoPlant(SystemParams())
    p.reset(Q0)
    p.apply(np.zeros(10))
    p.set_brakes(np.ones(10, dtype=bool))
    p.step(20)  # the 20 ms engagement delay: the arm falls freely meanwhile
    q_fell = p.q()
    p.step(30)  # the brake stops what was moving
    q_engaged = p.q()
    for _ in range(600):
        p.step(5)  # 3 s with zero torque, the platform swinging at 0.05 rad
    drift = np.abs(p.q() - q_engaged)
    assert np.all(p.brakes_engaged()[1:]) and not p.brakes_engaged()[0]
    assert drift[3:5].max() < 1e-4  # masses: < 0.1 mm
    assert drift[5:].max() < 2e-4  # arm: < 0.2 mrad (joint 2 carries 59 N m of gravity)
    assert np.abs(q_fell - Q0)[5:].max() < 5e-3  # what fell during the delay
    assert np.abs(q_engaged - q_fell)[5:].max() < 5e-3  # and while the brake stopped it


def test_a_released_brake_lets_go_and_a_brake_slips_above_its_holding_torque() -> None:
    p = MujocoPlant(SystemParams())
    p.reset(Q0)
    p.set_brakes(np.ones(10, dtype=bool))
    p.step(100)
    p.set_brakes(np.zeros(10, dtype=bool))
    q0 = p.q()
    p.step(200)
    assert abs(p.q()[6] - q0[6]) > 0.05  # joint 2 falls once released
    weak = MujocoPlant(SystemParams())
    weak.reset(Q0)
    weak.brake_holding[:] = 1.0  # 1 N m / 1 N: far below the 59 N m gravity load of joint 2
    weak.set_brakes(np.ones(10, dtype=bool))
    q0 = weak.q()
    weak.step(500)
    assert abs(weak.q()[6] - q0[6]) > 0.05


def _nodes() -> tuple[DriveNodes, CanProtocol]:
    proto = CanProtocol()
    return DriveNodes(
        proto, command_timeout=0.1, controller_timeout=0.3, heartbeat_period=0.1
    ), proto


def _feed(nodes: DriveNodes, frames: list[tuple[int, bytes]], now: float) -> None:
    for f in to_messages(frames):
        nodes.feed(f, now)


def test_brakes_engage_unless_operational_and_release_only_on_enabled_commands() -> None:
    nodes, proto = _nodes()
    assert nodes.brakes()[1:].all() and not nodes.brakes()[0]  # idle at power-up: braked
    _feed(nodes, [proto.encode_heartbeat(Node.CONTROLLER, NodeState.OPERATIONAL, 0)], 0.0)
    _feed(nodes, proto.encode_commands(np.ones(10), 0, enable=False), 0.0)
    nodes.output(0.0)
    assert nodes.brakes()[1:].all()  # disabled commands do not release
    _feed(nodes, proto.encode_commands(np.ones(10), 1, enable=True), 0.01)
    u = nodes.output(0.01)
    assert not nodes.brakes().any() and u[3] == 1.0  # enabled: released, applied
    nodes.output(0.2)  # command timeout (0.1 s)
    assert nodes.brakes()[1:].all()
    _feed(nodes, proto.encode_commands(np.ones(10), 2, enable=True), 0.21)
    nodes.output(0.21)
    assert not nodes.brakes().any()
    # the controller's heartbeat in state stopping brakes even with enabled commands
    _feed(nodes, [proto.encode_heartbeat(Node.CONTROLLER, NodeState.STOPPING, 1)], 0.22)
    _feed(nodes, proto.encode_commands(np.ones(10), 3, enable=True), 0.22)
    assert not nodes.output(0.22).any() and nodes.brakes()[1:].all()
    assert nodes.counters.controller_stopping == 1


def _brake_event(hold_torque: bool, estop: bool = False) -> tuple[float, np.ndarray]:
    """Drives holding the arm (the controller's gravity-compensated hold), then disabled zeros
    (or an e-stop): the largest arm excursion over the 0.15 s after the stop [rad], and what
    the drives applied 10 ms after it."""
    nodes, proto = _nodes()
    params = SystemParams()
    plant = MujocoPlant(params)
    plant.reset(Q0)
    hold = GravityHold(PlatformDynamics(params), plant.actuator_limits())
    hold.capture(Q0)
    _feed(nodes, [proto.encode_heartbeat(Node.CONTROLLER, NodeState.OPERATIONAL, 0)], 0.0)
    worst, applied, q_stop = 0.0, np.zeros(10), Q0
    for k in range(50):  # 0.25 s at 200 Hz: 0.1 s enabled, then the stop
        t = k * 0.005
        if k == 20:
            q_stop = plant.q()
            if estop:
                stop = proto.encode_estop(Node.ARM, EstopAction.STOP, EstopReason.OPERATOR, 0)
                _feed(nodes, [stop], t)
        enabled = k < 20
        u_cmd = hold.update(plant.q(), plant.qdot()) if enabled else np.zeros(10)
        _feed(nodes, proto.encode_commands(u_cmd, k, enabled), t)
        u = nodes.output(t, engaged=plant.brakes_on if hold_torque else None)
        if k == 22:
            applied = u
        plant.set_brakes(nodes.brakes())
        plant.apply(u)
        plant.step(5)
        if k >= 20:
            worst = max(worst, float(np.max(np.abs(plant.q()[5:] - q_stop[5:]))))
    return worst, applied


def test_a_stopping_drive_keeps_its_torque_until_its_brake_holds() -> None:
    held, applied = _brake_event(hold_torque=True)
    fell, zeroed = _brake_event(hold_torque=False)
    print(f"\nbrake event: torque kept {held * 1e3:.3f} mrad, dropped {fell * 1e3:.2f} mrad")
    assert abs(applied[4]) > 50.0  # joint 2's gravity torque, held while the brake closes
    assert not zeroed.any()
    _, at_estop = _brake_event(hold_torque=True, estop=True)
    assert not at_estop.any()  # an e-stop removes the torque at once (safe torque off)
    assert held < 1e-4  # measured 0.05 mrad: the torque held until the brake closed
    assert fell > 2e-3  # measured 4.5 mrad of free fall in the brake's 20 ms


def test_a_payload_step_keeps_the_state_and_loads_the_arm() -> None:
    p = MujocoPlant(SystemParams())
    p.reset(Q0)
    p.step(10)
    q, g = p.q(), p.bias_forces()[6]
    p.add_arm_payload(2.0)
    assert np.array_equal(p.q(), q)
    p.step(1)
    assert abs(p.bias_forces()[6]) > abs(g) + 1.0  # joint 2 carries the payload's weight


def test_a_payload_sits_at_the_flange_and_leaves_no_trace_when_dropped() -> None:
    p = MujocoPlant(SystemParams())
    p.reset(Q0)
    m, body = p.model, p._tool_body()
    own = (float(m.body_mass[body]), m.body_ipos[body].copy(), m.body_inertia[body].copy())
    com_before, flange = p.data.xipos[body].copy(), p.data.site_xpos[m.site("flange").id].copy()
    p.add_arm_payload(1.0)  # the last body weighs 1 kg: the CoM moves half-way to the flange
    mujoco.mj_forward(m, p.data)
    assert p.payload == 1.0 and m.body_mass[body] == own[0] + 1.0
    assert np.allclose(p.data.xipos[body], (own[0] * com_before + flange) / (own[0] + 1.0))
    assert np.all(m.body_inertia[body][:2] > own[2][:2])  # the point mass off the CoM
    p.add_arm_payload(-1.0)
    assert p.payload == 0.0 and m.body_mass[body] == own[0]
    assert np.allclose(m.body_ipos[body], own[1]) and np.allclose(m.body_inertia[body], own[2])


def test_drive_heartbeats_keep_their_grid() -> None:
    nodes, _ = _nodes()
    rng = np.random.default_rng(5)
    sent, now = 0, 0.0
    while now < 10.0:  # the plant's 200 Hz loop, each call 0 to 2 ms late
        sent += bool(nodes.heartbeats(now))
        now = round(now / 0.005 + 1) * 0.005 + rng.uniform(0.0, 0.002)
    assert sent == 100  # 10 Hz, not 9.6 Hz
