"""ComOffsetObserver against hand-solved cases: a robot held at rest at a lean only a CoM error
explains (the error decays as the double pole predicts; the estimate converges to that error at any
yaw), its gate, hold and bound, its two clocks, its ports, the lean its corrected_x carries, and
BodyController's com_offset against a plant whose CoM is moved."""

import dataclasses
import math

import numpy as np
import pytest
from pydrake.multibody.tree import SpatialInertia
from pydrake.systems.analysis import Simulator

from wallbounce.contact import clearance
from wallbounce.contact.geometry import BoxFootprint, Environment
from wallbounce.contact.scene import Scene, SceneBox
from wallbounce.control.body_controller import BodyController, standing_still
from wallbounce.control.cache import PlantKinematics
from wallbounce.control.offset_observer import (
    MAX_GAP,
    ComOffsetObserver,
    ObserverParams,
    contact_point_momentum,
    corrected_state,
)
from wallbounce.control.plan_follower import com_lean
from wallbounce.model import layout, srb
from wallbounce.model.robot import NOMINAL_ARM_POSITIONS
from wallbounce.model.srb import SrbParameters


@pytest.fixture(scope="module")
def model(shmoobot):
    plant, instance, _ = shmoobot
    return SrbParameters.from_plant(plant, instance)


def _pose(model, yaw=0.0, pitch=0.03, roll=-0.02):
    """A state at rest (no momentum) at this body orientation, arms nominal."""
    x = srb.upright_states(model, [[0.2, -0.1]], [[0.0, 0.0]], yaw)[0]
    x[layout.PITCH], x[layout.ROLL] = pitch, roll
    x[layout.BASE_MOMENTUM] = 0.0
    return x


def _held_pose_run(observer, x, duration, dt):
    """Steps the observer on x held still (a robot at rest, held at its lean: its angular momentum
    constant); returns the times and estimates (the observer starting from h_hat = l)."""
    state = np.concatenate([x[layout.ANGULAR_MOMENTUM][:2], np.zeros(4)])
    times, estimates = [0.0], [state[2:4].copy()]
    for k in range(1, int(round(duration / dt)) + 1):
        state = observer.step(x, state, dt)
        times.append(k * dt)
        estimates.append(state[2:4].copy())
    return np.array(times), np.array(estimates)


def _balancing_offset(model, x):
    """The CoM error (heading frame, m) that balances the model at rest at x: the one that puts the CoM
    above the ball, minus the horizontal offset of R com_B (hand-solved from the rotation)."""
    r = srb.rotation_zyx(x[None, layout.EULER])[0] @ model.com_B
    c, s = math.cos(x[layout.YAW]), math.sin(x[layout.YAW])
    return -np.array([c * r[0] + s * r[1], -s * r[0] + c * r[1]])


@pytest.mark.parametrize("yaw", [0.0, 2.3])
def test_a_constant_offset_is_estimated_without_steady_state_error(model, yaw):
    """A robot at rest at a lean where the model says it falls: only a CoM error explains it, and the
    observer finds the one that balances it. Error dynamics s^2 + 2 w s + w^2 from h_hat = l: the
    estimate's error is (1 + w t) e^(-w t) of the offset (hand-solved), then zero; in the heading
    frame, at any yaw (the world torque turns with the yaw, the heading-frame estimate does not)."""
    params = ObserverParams(bandwidth=4.0, update_period=0.001, gate=10.0)
    observer = ComOffsetObserver(model, params)
    x = _pose(model, yaw)
    offset = _balancing_offset(model, x)
    assert np.abs(offset).min() > 0.005
    times, estimates = _held_pose_run(observer, x, 4.0, params.update_period)
    w = params.bandwidth
    for t in (0.25, 0.5, 1.0):
        k = int(round(t / params.update_period))
        expected = offset * (1.0 - (1.0 + w * t) * math.exp(-w * t))
        np.testing.assert_allclose(estimates[k], expected, atol=1e-4)  # forward Euler at 1 ms
    np.testing.assert_allclose(estimates[-1], offset, atol=1e-6)


def test_a_shove_is_not_learnt_and_the_estimate_is_bounded(model):
    params = ObserverParams(bandwidth=4.0, update_period=0.001, gate=1.0, max_offset=0.04)
    observer = ComOffsetObserver(model, params)
    dt = params.update_period
    x = _pose(model)
    offset = _balancing_offset(model, x)
    state = np.concatenate([x[layout.ANGULAR_MOMENTUM][:2], np.zeros(4)])
    for _ in range(4000):  # converged (the first test)
        state = observer.step(x, state, dt)
    np.testing.assert_allclose(state[2:4], offset, atol=1e-6)
    # A shove: the momentum grows by 30 N m for 0.3 s, past the gate within a few tens of ms.
    shoved, tripped = x.copy(), None
    for k in range(300):
        shoved[3] += 30.0 * dt
        state = observer.step(shoved, state, dt)
        tripped = k if tripped is None and state[4] > 0 else tripped
    assert tripped is not None and tripped < 100  # ms
    # What it learnt while the innovation built up: L2 / (m g) times its integral, 2 mm (the shove's
    # 30 N m would be a 15 cm CoM error).
    assert 1e-4 < np.abs(state[2:4] - offset).max() < 0.0025
    held = state[2:4].copy()
    np.testing.assert_array_equal(state[:2], shoved[2:4])  # h_hat restarted from the measurement
    # It holds for hold_time after the last trip, then learns again.
    for _ in range(int(state[4] / dt) - 1):
        state = observer.step(x, state, dt)
    np.testing.assert_array_equal(state[2:4], held)
    x_balanced = _pose(model, pitch=math.atan2(-model.com_B[0], model.com_B[2]), roll=0.0)  # zero offset
    for _ in range(201):
        state = observer.step(x_balanced, state, dt)
    w, t = params.bandwidth, 200 * dt  # towards the new truth, zero, as from a fresh start
    np.testing.assert_allclose(state[2:4], held * (1.0 + w * t) * math.exp(-w * t), rtol=5e-3)  # Euler at 1 ms
    # An implausible offset (a lean of 0.35 rad held at rest: 16 cm) saturates at the bound (anti-windup) ...
    leaning = _pose(model, pitch=0.35, roll=-0.3)
    observer = ComOffsetObserver(model, dataclasses.replace(params, gate=100.0))  # a 30 N m torque: learnt
    _, estimates = _held_pose_run(observer, leaning, 3.0, params.update_period)
    np.testing.assert_allclose(estimates[-1], [-0.04, -0.04])
    assert np.abs(estimates).max() <= 0.04
    # ... and comes off it as soon as the cause goes, as from a fresh start: no excess to unwind.
    state = np.concatenate([x_balanced[layout.ANGULAR_MOMENTUM][:2], estimates[-1], [0.0, 0.0]])
    for _ in range(300):
        state = observer.step(x_balanced, state, params.update_period)
    w, t = params.bandwidth, 0.3
    np.testing.assert_allclose(state[2:4], estimates[-1] * (1.0 + w * t) * math.exp(-w * t), rtol=5e-3)


def test_noise_on_the_state_does_not_trip_the_gate(model):
    """A fresh sample of noise on h every update (std 0.1 kg m^2/s: the innovation passes the gate in
    single samples now and then), the offset is learnt and the estimate never held; two samples in
    a row past it trip it."""
    params = ObserverParams(update_period=0.005)
    observer = ComOffsetObserver(model, params)
    x = _pose(model)
    offset = _balancing_offset(model, x)
    rng = np.random.default_rng(7)
    state = np.concatenate([x[layout.ANGULAR_MOMENTUM][:2], np.zeros(4)])
    outliers = 0
    for _ in range(600):  # 3 s
        noisy = x.copy()
        noisy[2:4] += rng.normal(0.0, 0.1, 2)
        state = observer.step(noisy, state, params.update_period)
        assert state[4] == 0.0  # never held
        outliers += int(state[5])
    assert outliers > 0
    np.testing.assert_allclose(state[2:4], offset, atol=1e-3)
    jump = x.copy()
    jump[2:4] += 2.0
    state = observer.step(jump, state, params.update_period)
    assert state[5] == 1.0 and state[4] == 0.0
    state = observer.step(jump, state, params.update_period)
    assert state[4] == params.hold_time


def _context_at(observer, x, hands, start):
    """A fresh context at time `start` (s), x and the hands (6) fixed (a per-command clock's last
    command at `start` too)."""
    context = observer.CreateDefaultContext()
    context.SetTime(start)
    if observer.per_command:
        context.get_mutable_discrete_state_vector()[6] = start
    observer.get_x_input_port().FixValue(context, x)
    observer.get_end_effector_positions_input_port().FixValue(context, hands)
    return context


def _advance(observer, context, until):
    """Advances the observer's context to `until` (s) on its clock: periodic, or per command (a
    forced update every millisecond)."""
    if not observer.per_command:
        Simulator(observer, context).AdvanceTo(until)
        return
    for k in range(1, int(round((until - context.get_time()) / 0.001)) + 1):
        context.SetTime(context.get_time() + 0.001)
        values = observer.AllocateDiscreteVariables()
        observer.CalcForcedDiscreteVariableUpdate(context, values)
        context.SetDiscreteState(values)


def _learns(observer, x, hands, start, duration=0.05):
    """Whether the observer, from a fresh state at time `start` (s) on x held still (an innovation
    below the gate) with the hands at `hands` (6), moves its estimate within `duration`."""
    context = _context_at(observer, x, hands, start)
    _advance(observer, context, start + duration)
    return bool(np.abs(observer.estimate(context)).max() > 1e-5)


FAR_HANDS = [-5.0, 5.0, 0.9, -5.0, 5.2, 0.9]  # metres from anything


@pytest.mark.parametrize("per_command", [False, True])
def test_a_hand_at_a_wall_holds_the_estimate(model, per_command):
    wall = BoxFootprint.from_segment([1.0, -1.0], [1.0, 1.0], 0.1, 2.0)  # face at x = 0.95
    observer = ComOffsetObserver(model, ObserverParams(update_period=0.001), per_command,
                                 Scene(walls=(SceneBox("wall", wall),)))
    x = _pose(model)
    x[2:4] += 0.2  # an innovation below the gate
    for hand_x, learns in ((0.95 - model.arms.hand_radius - 0.01, False), (0.5, True)):
        hands = [hand_x, 0.2, 0.9, 0.3, -0.2, 0.9]
        assert _learns(observer, x, hands, 0.0) == learns


@pytest.mark.parametrize("per_command", [False, True])
def test_the_body_near_an_obstacle_holds_the_estimate_once_it_is_there(model, per_command):
    """The column or the ball within contact_margin of an obstacle (its force on the body unmeasured)
    holds the estimate, from the obstacle's appear time on; before it, and far from it (the ball on
    the floor, which is no shape of the scene), the estimate learns."""
    params = ObserverParams(update_period=0.001)
    x = _pose(model)
    x[2:4] += 0.2  # an innovation below the gate

    def box_at(face_x):  # a box whose -x face is at face_x, beside the robot (ball at x = 0.2)
        return BoxFootprint((face_x + 0.15, -0.1), 0.0, (0.15, 0.3, 0.4))

    far = box_at(1.5)
    gap = clearance.gaps(model, Environment([far]), x[None], 0.0)[0].min()  # to the face: falls as it nears
    near = box_at(1.5 - gap + 0.01)  # the body's nearest sphere 1 cm off its face
    np.testing.assert_allclose(clearance.gaps(model, Environment([near]), x[None], 0.0)[0].min(), 0.01, atol=1e-9)
    assert params.contact_margin > 0.01
    appears = 1.0
    for box, start, learns in ((near, appears + 0.1, False), (near, appears - 0.2, True), (far, appears + 0.1, True)):
        scene = Scene(obstacles=(SceneBox("box", box, appears),))
        observer = ComOffsetObserver(model, params, per_command, scene)
        assert _learns(observer, x, FAR_HANDS, start) == learns
    # The hold outlasts the contact by hold_time: an obstacle that appears mid-run stops the learning.
    observer = ComOffsetObserver(model, params, per_command, Scene(obstacles=(SceneBox("box", near, appears),)))
    context = _context_at(observer, x, FAR_HANDS, appears - 0.05)
    _advance(observer, context, appears + 0.2)
    assert context.get_discrete_state_vector().get_value()[4] > 0.0  # holding
    learnt = observer.estimate(context)
    assert np.abs(learnt).max() > 1e-5  # before it appeared
    _advance(observer, context, appears + 0.3)
    np.testing.assert_array_equal(observer.estimate(context), learnt)


def test_a_drive_force_is_not_a_com_offset(model):
    """Accelerating the ball, the floor's force f turns l about the ball centre by -r e_z x f; about
    the contact point it adds nothing, so a robot that accelerates as the model says teaches nothing."""
    params = ObserverParams(update_period=0.001, gate=10.0)
    observer = ComOffsetObserver(model, params)
    dt, force = params.update_period, np.array([12.0, -5.0])
    x = _pose(model, pitch=math.atan2(-model.com_B[0], model.com_B[2]), roll=0.0)  # balanced
    state = np.concatenate([contact_point_momentum(model, x), np.zeros(4)])
    for _ in range(500):
        state = observer.step(x, state, dt)
        x[layout.MOMENTUM] += dt * force
        x[layout.ANGULAR_MOMENTUM][:2] -= dt * model.ball_radius * np.array([-force[1], force[0]])
    assert np.abs(x[layout.MOMENTUM]).max() < 0.3 * model.effective_mass  # slower than max_speed
    np.testing.assert_allclose(state[2:4], [0.0, 0.0], atol=1e-9)


def test_on_the_move_the_estimate_holds(model):
    """Faster than max_speed the estimate holds and h_hat follows the measurement; slower, it learns,
    from hold_time after it was last faster."""
    params = ObserverParams(update_period=0.001, max_speed=0.3)
    observer = ComOffsetObserver(model, params)
    x = _pose(model)  # at rest it would learn _balancing_offset
    for speed, learns in ((0.4, False), (0.2, True)):
        moving = x.copy()
        moving[layout.MOMENTUM] = [speed * model.effective_mass * 0.6, -speed * model.effective_mass * 0.8]
        state = np.concatenate([contact_point_momentum(model, moving), np.zeros(4)])
        for _ in range(50):
            state = observer.step(moving, state, params.update_period)
        assert (np.abs(state[2:4]).max() > 1e-4) == learns
        if not learns:
            np.testing.assert_array_equal(state[:2], contact_point_momentum(model, moving))
            fast = state
    # Slowed down from the move: a drive's model errors linger, so it holds for hold_time, then learns.
    slow = x.copy()
    slow[layout.MOMENTUM] = [0.2 * model.effective_mass * 0.6, -0.2 * model.effective_mass * 0.8]
    state = fast
    for _ in range(int(round(params.hold_time / params.update_period)) - 1):
        state = observer.step(slow, state, params.update_period)
    np.testing.assert_array_equal(state[2:4], fast[2:4])
    for _ in range(50):
        state = observer.step(slow, state, params.update_period)
    assert np.abs(state[2:4] - fast[2:4]).max() > 1e-4


def test_ports_and_outputs(model):
    observer = ComOffsetObserver(model)
    sizes = {observer.get_input_port(i).get_name(): observer.get_input_port(i).size()
             for i in range(observer.num_input_ports())}
    assert sizes == {"x": layout.STATE_SIZE, "end_effector_positions": 6}
    assert observer.get_com_offset_output_port().size() == 2
    assert observer.get_corrected_x_output_port().size() == layout.STATE_SIZE
    context = observer.CreateDefaultContext()
    assert context.get_discrete_state_vector().size() == 6
    initial = [0.3, 0.1, 0.02, -0.01, 0.0, 0.0]
    context.get_mutable_discrete_state_vector().SetFromVector(initial)
    x = _pose(model, yaw=0.8)
    observer.get_x_input_port().FixValue(context, x)
    np.testing.assert_array_equal(observer.get_com_offset_output_port().Eval(context), [0.02, -0.01])
    np.testing.assert_allclose(observer.get_corrected_x_output_port().Eval(context),
                               corrected_state(model, x, [0.02, -0.01]))
    # A non-finite x: corrected_x passes it through, the state holds, the guard counts it.
    bad = x.copy()
    bad[3] = np.nan
    observer.get_x_input_port().FixValue(context, bad)
    assert np.isnan(observer.get_corrected_x_output_port().Eval(context)[3])
    simulator = Simulator(observer, context)
    simulator.AdvanceTo(0.02)
    np.testing.assert_array_equal(context.get_discrete_state_vector().get_value(), initial)
    assert observer.guard.count > 0


def test_corrected_x_puts_the_models_com_where_the_estimate_does(model):
    """The model's CoM lean at corrected_x is the lean of its CoM moved by the offset in the heading
    frame (computed here from the rotation, not from the pitch and roll shifts)."""
    offset = np.array([0.02, 0.015])
    for yaw, pitch, roll in ((0.0, 0.0, 0.0), (1.9, 0.06, -0.04), (-2.5, -0.08, 0.05)):
        x = _pose(model, yaw, pitch, roll)
        r = srb.rotation_zyx(x[None, layout.EULER])[0] @ model.com_B
        c, s = math.cos(yaw), math.sin(yaw)
        forward, left = c * r[0] + s * r[1] + offset[0], -s * r[0] + c * r[1] + offset[1]
        expected = (math.atan2(forward, r[2]), -math.atan2(left, r[2]))
        got = com_lean(corrected_state(model, x, offset)[layout.EULER], model.com_B)
        np.testing.assert_allclose(got, expected, atol=2e-3)  # first order in a 2.5-degree shift
        assert corrected_state(model, x, offset)[layout.YAW] == x[layout.YAW]


def test_per_command_advances_by_the_robot_time_since_the_last_command(model):
    """Forced updates at irregular times integrate what the periodic clock does over the same time;
    after a gap longer than MAX_GAP the estimate holds and h_hat restarts."""
    params = ObserverParams(update_period=0.002)
    periodic = ComOffsetObserver(model, params)
    per_command = ComOffsetObserver(model, params, per_command=True)
    context = per_command.CreateDefaultContext()
    assert context.get_discrete_state_vector().size() == 7
    x = _pose(model)
    x[2:4] += [0.1, -0.05]
    per_command.get_x_input_port().FixValue(context, x)

    def latch(t):
        context.SetTime(t)
        values = per_command.AllocateDiscreteVariables()
        per_command.CalcForcedDiscreteVariableUpdate(context, values)
        context.SetDiscreteState(values)

    latch(0.0)
    reference = context.get_discrete_state_vector().get_value()[:6].copy()
    t = 0.0
    for interval in (0.004, 0.010, 0.002, 0.006):  # multiples of the period: the same Euler steps
        t += interval
        latch(t)
        for _ in range(round(interval / params.update_period)):
            reference = periodic.step(x, reference, params.update_period)
        np.testing.assert_allclose(context.get_discrete_state_vector().get_value()[:6], reference, atol=1e-12)
    assert np.abs(reference[2:]).max() > 1e-6
    before = context.get_discrete_state_vector().get_value().copy()
    latch(t + 2 * MAX_GAP)
    after = context.get_discrete_state_vector().get_value()
    np.testing.assert_array_equal(after[2:4], before[2:4])
    np.testing.assert_array_equal(after[:2], contact_point_momentum(model, x))
    assert after[4] == ObserverParams().hold_time  # and holds on
    assert after[6] == t + 2 * MAX_GAP


def test_parameters_are_checked(model):
    with pytest.raises(ValueError, match="too fast"):
        ComOffsetObserver(model, dataclasses.replace(ObserverParams(), bandwidth=30.0, update_period=0.005))


def test_body_controller_balances_its_com_moved_by_the_offset(shmoobot):
    """BodyController with `com_offset` commands what a BodyController of a plant whose CoM is there
    commands (the reference: the body's spatial inertia moved in its kinematics context)."""
    plant, instance, indices = shmoobot
    yaw, body_shift = 2.1, np.array([0.02, -0.015, 0.0])
    moved = PlantKinematics(plant)
    body = plant.GetBodyByName("body", instance)
    nominal = body.default_spatial_inertia()
    body.SetSpatialInertiaInBodyFrame(moved.context, SpatialInertia(
        nominal.get_mass(), nominal.get_com() + body_shift, nominal.get_unit_inertia()))
    q, v = np.zeros(indices.nq), np.zeros(indices.nv)
    q[indices.base_q], q[indices.arm_q] = (0.1, -0.3, yaw, 0.0, 0.0), NOMINAL_ARM_POSITIONS
    v[indices.base_v] = (0.05, -0.02, 0.1, 0.2, -0.1)
    state = np.concatenate([q, v])
    reference = BodyController(plant, instance, kinematics=moved)
    with_offset = BodyController(plant, instance)
    com = [plant.CalcCenterOfMassPositionInWorld(k.at(state), [instance])
           for k in (moved, PlantKinematics(plant))]
    shift_w = com[0] - com[1]
    assert abs(shift_w[2]) < 1e-12  # upright: a horizontal shift of the body is a horizontal one of the CoM
    c, s = math.cos(yaw), math.sin(yaw)
    offset = [c * shift_w[0] + s * shift_w[1], -s * shift_w[0] + c * shift_w[1]]
    torques = []
    for controller, com_offset in ((reference, None), (with_offset, offset)):
        context = controller.CreateDefaultContext()
        controller.get_plant_state_input_port().FixValue(context, state)
        controller.get_desired_state_input_port().FixValue(context, standing_still((0.12, -0.28), yaw))
        if com_offset is not None:
            controller.get_com_offset_input_port().FixValue(context, com_offset)
        torques.append(controller.get_ball_torque_output_port().Eval(context))
    np.testing.assert_allclose(torques[1], torques[0], rtol=1e-9, atol=1e-9)
    assert np.abs(torques[0]).max() > 1.0
    # A non-finite offset: zero torque, as any non-finite input.
    context = with_offset.CreateDefaultContext()
    with_offset.get_plant_state_input_port().FixValue(context, state)
    with_offset.get_com_offset_input_port().FixValue(context, [np.nan, 0.0])
    np.testing.assert_array_equal(with_offset.get_ball_torque_output_port().Eval(context), [0.0, 0.0])
