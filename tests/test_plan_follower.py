"""PlanFollower and PlanLatency: plans into desired values, plans released after their solve time."""

import copy
import dataclasses

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator

from wallbounce.control.arm_controller import ArmControllerParams, impedance_torques
from wallbounce.control.body_controller import D_LEAN, D_POSITION, D_VELOCITY, D_YAW, DESIRED_SIZE, standing_still
from wallbounce.control.plan_follower import PlanFollower, com_lean, impedance_lead_time
from wallbounce.model import layout, srb, srb_compiled
from wallbounce.model.robot import NOMINAL_ARM_POSITIONS
from wallbounce.mpc.latency import PlanLatency, latency_poll_period
from wallbounce.mpc.plan import Plan
from wallbounce.mpc.system import STAT_SOLVE_TIME, STATISTICS_SIZE


@pytest.fixture(scope="module")
def model():
    return srb.SrbParameters.from_model()


def moving_plan(model, start=0.0, velocity=0.5, force=(-10.0, 0.0, 0.0)):
    times = start + np.linspace(0.0, 1.0, 11)
    states = np.zeros((11, layout.STATE_SIZE))
    states[:, layout.POSITION.start] = 1.0 + velocity * (times - start)
    states[:, layout.POSITION.start + 1] = 2.0
    states[:, layout.YAW] = 0.3
    states[:, layout.ARM_POSITIONS] = NOMINAL_ARM_POSITIONS + 0.1
    A = srb.momentum_matrix(model, states[:, layout.EULER])
    states[:, layout.BASE_MOMENTUM] = np.einsum("kij,j->ki", A, [velocity, 0, 0, 0, 0])
    inputs = np.zeros((11, 15))
    inputs[:, 3:6] = force
    return Plan(times=times, states=states, inputs=inputs, contact_forces=inputs[:, 3:9].reshape(11, 2, 3),
                normal_forces=np.zeros((11, 2)), hand_positions=np.zeros((11, 2, 3)))


def _follower(model, plan, t, x=None):
    follower = PlanFollower(model)
    context = follower.CreateDefaultContext()
    context.SetTime(t)
    follower.GetInputPort("plan").FixValue(context, AbstractValue.Make(plan))
    fallback = np.zeros(layout.STATE_SIZE) if x is None else x
    follower.GetInputPort("x").FixValue(context, fallback)
    return follower, context


def test_ports(model):
    follower = PlanFollower(model)
    assert [follower.get_input_port(i).get_name() for i in range(2)] == ["plan", "x"]
    sizes = {follower.get_output_port(i).get_name(): follower.get_output_port(i).size() for i in range(4)}
    assert sizes == {"desired_state": DESIRED_SIZE, "desired_arm_positions": 6, "contact_force": 6, "drive_force": 3}


def test_desired_values_from_the_plan_hand_solved(model):
    follower, context = _follower(model, moving_plan(model), 0.5)
    desired = follower.GetOutputPort("desired_state").Eval(context)
    np.testing.assert_allclose(desired[D_POSITION], [1.25, 2.0], atol=1e-12)
    np.testing.assert_allclose(desired[D_VELOCITY], [0.5, 0.0], atol=1e-12)
    assert desired[D_YAW] == pytest.approx(0.3)
    # Upright: the CoM lean is the CoM's offset in the body frame (arms nominal, slightly forward).
    np.testing.assert_allclose(desired[D_LEAN], [np.arctan2(model.com_B[0], model.com_B[2]), 0.0], atol=1e-12)
    np.testing.assert_allclose(follower.GetOutputPort("desired_arm_positions").Eval(context), NOMINAL_ARM_POSITIONS + 0.1)
    np.testing.assert_allclose(follower.GetOutputPort("contact_force").Eval(context), [-10, 0, 0, 0, 0, 0])


def test_contact_force_is_held_over_each_stage_for_either_mpcs_plan(model):
    # A force ramp over the knots: between two knots the follower asks for the earlier knot's force,
    # as the hybrid plan's inputs are held; a contact-implicit plan (13 inputs) is followed the same way.
    plan = moving_plan(model)
    ramp = np.zeros((11, 2, 3))
    ramp[:, 0, 0] = -np.arange(11.0)
    for inputs in (plan.inputs, np.zeros((11, 13))):
        ramped = Plan(times=plan.times, states=plan.states, inputs=inputs, contact_forces=ramp,
                      normal_forces=np.zeros((11, 2)), hand_positions=np.zeros((11, 2, 3)))
        follower, context = _follower(model, ramped, 0.45)  # between knots 4 (0.4 s) and 5
        np.testing.assert_allclose(follower.GetOutputPort("contact_force").Eval(context), [-4, 0, 0, 0, 0, 0])
        np.testing.assert_allclose(ramped.held_contact_force_at(0.45), ramp[4])


def test_drive_force_is_the_plans_f_imbd_held_over_each_stage(model):
    # Both MPCs' inputs start with f_IMBD (fx, fy, tau_z); between knots the earlier knot's holds.
    plan = moving_plan(model)
    for width in (15, 13):
        inputs = np.zeros((11, width))
        inputs[:, 0], inputs[:, 1], inputs[:, 2] = np.arange(11.0), -2.0, 9.0
        ramped = Plan(times=plan.times, states=plan.states, inputs=inputs, contact_forces=plan.contact_forces,
                      normal_forces=np.zeros((11, 2)), hand_positions=np.zeros((11, 2, 3)))
        follower, context = _follower(model, ramped, 0.45)
        np.testing.assert_allclose(follower.GetOutputPort("drive_force").Eval(context), [4.0, -2.0, 9.0])


def test_com_lean_of_a_pitched_body(model):
    """Pitched by theta with the CoM on the body axis, the lean is theta forward."""
    lean = com_lean(np.array([0.7, 0.1, 0.0]), np.array([0.0, 0.0, 0.45]))
    np.testing.assert_allclose(lean, [0.1, 0.0], atol=1e-12)
    lean = com_lean(np.array([0.0, 0.0, 0.05]), np.array([0.0, 0.0, 0.45]))
    np.testing.assert_allclose(lean, [0.0, 0.05], atol=1e-12)  # roll leans right (positive)


@pytest.mark.parametrize("case", ["stale", "empty", "nan"])
def test_fallback_stands_still_with_arms_nominal(model, case):
    x = np.zeros(layout.STATE_SIZE)
    x[layout.POSITION] = [4.0, -1.0]
    x[layout.YAW] = 0.2
    plan = {"stale": moving_plan(model), "empty": Plan.empty()}.get(case)
    t = 2.0 if case == "stale" else 0.5
    if case == "nan":
        plan = moving_plan(model)
        states = plan.states.copy()
        states[3, 0] = np.nan
        plan = dataclasses.replace(plan, states=states)
    follower, context = _follower(model, plan, t, x)
    np.testing.assert_allclose(follower.GetOutputPort("desired_state").Eval(context), standing_still([4.0, -1.0], 0.2))
    np.testing.assert_allclose(follower.GetOutputPort("desired_arm_positions").Eval(context), NOMINAL_ARM_POSITIONS)
    np.testing.assert_array_equal(follower.GetOutputPort("contact_force").Eval(context), np.zeros(6))
    np.testing.assert_array_equal(follower.GetOutputPort("drive_force").Eval(context), np.zeros(3))


def test_latency_releases_each_plan_after_its_solve_time(model):
    latency = PlanLatency(period=1e-3)
    context = latency.CreateDefaultContext()
    statistics = np.zeros(STATISTICS_SIZE)
    statistics[STAT_SOLVE_TIME] = 0.02
    latency.GetInputPort("statistics").FixValue(context, statistics)
    first = moving_plan(model, start=0.0)
    latency.GetInputPort("plan").FixValue(context, AbstractValue.Make(first))
    simulator = Simulator(latency, context)
    simulator.AdvanceTo(0.0195)
    assert latency.get_output_port().Eval(context).num_knots == 0  # not yet
    simulator.AdvanceTo(0.0205)
    assert latency.get_output_port().Eval(context) == first
    second = moving_plan(model, start=0.05, velocity=0.2)
    latency.GetInputPort("plan").FixValue(context, AbstractValue.Make(second))
    simulator.AdvanceTo(0.065)
    assert latency.get_output_port().Eval(context) == first  # the second is still being "solved"
    simulator.AdvanceTo(0.0705)
    assert latency.get_output_port().Eval(context) == second
    fixed = PlanLatency(fixed_latency=0.0)
    fixed_context = fixed.CreateDefaultContext()
    fixed.GetInputPort("statistics").FixValue(fixed_context, statistics)
    fixed.GetInputPort("plan").FixValue(fixed_context, AbstractValue.Make(first))
    Simulator(fixed, fixed_context).AdvanceTo(0.001)
    assert fixed.get_output_port().Eval(fixed_context) == first


def test_latency_poll_period_divides_the_mpc_period_and_the_latency(model):
    assert latency_poll_period(1 / 15, 0.02) == pytest.approx(1 / 150)
    assert latency_poll_period(1 / 200, 0.02) == pytest.approx(0.005)
    assert latency_poll_period(1 / 200, 0.0213) == 1e-3  # 0.1 ms would be finer than the finest
    assert latency_poll_period(1 / 200, -1.0) == latency_poll_period(1 / 200, 0.0) == 1e-3
    # A 15 Hz plan polled at 150 Hz is released exactly 20 ms after its tick at 1/15 s.
    period = latency_poll_period(1 / 15, 0.02)
    latency = PlanLatency(period, fixed_latency=0.02)
    context = latency.CreateDefaultContext()
    latency.GetInputPort("statistics").FixValue(context, np.zeros(STATISTICS_SIZE))
    plan = moving_plan(model, start=1 / 15)
    latency.GetInputPort("plan").FixValue(context, AbstractValue.Make(plan))
    simulator = Simulator(latency, context)
    simulator.AdvanceTo(1 / 15 + 0.02 - 1e-4)
    assert latency.get_output_port().Eval(context).num_knots == 0
    simulator.AdvanceTo(1 / 15 + 0.02 + 1e-4)
    assert latency.get_output_port().Eval(context) == plan


def test_a_plan_is_an_immutable_value_shared_by_its_copies(model):
    # Drake deep-copies PlanLatency's state around each of its updates; the plans in it are shared.
    states = moving_plan(model).states.copy()
    plan = dataclasses.replace(moving_plan(model), states=states)
    original = states.copy()
    states[0, 0] = 99.0  # the plan kept its own copy
    np.testing.assert_array_equal(plan.states, original)
    with pytest.raises(ValueError):
        plan.states[0, 0] = 99.0
    assert copy.deepcopy(plan) is plan
    value = AbstractValue.Make((((0.02, plan),), plan, 0.0))
    assert value.Clone().get_value()[1] is plan


def test_an_arm_pushing_into_its_contact_is_read_ahead_by_the_lead_time(model):
    """The arms' angles moving at 0.2 rad/s in the plan, read at 0.5 s with a lead of 0.0625 s: the left
    hand's planned force against its motion (the arm extending into its push) gets the angles of
    0.5625 s; with the force along its motion (a brace), or no force (the right arm), those of 0.5 s.
    The body's desired values and the force stay those of t."""
    plan = moving_plan(model)
    states = plan.states.copy()
    states[:, layout.ARM_POSITIONS] += 0.2 * (plan.times - plan.times[0])[:, None]
    k = model.arms
    q = NOMINAL_ARM_POSITIONS[:3] + 0.1 + 0.2 * 0.5
    motion_B = (srb_compiled.arm_in_body(k.axes[0], k.shoulder[0], k.elbow[0], k.wrist[0], q + 0.01)[0]
                - srb_compiled.arm_in_body(k.axes[0], k.shoulder[0], k.elbow[0], k.wrist[0], q)[0])
    motion_W = srb_compiled.rotation_zyx_one(states[0, layout.EULER]) @ motion_B
    for sign, left in ((-1.0, 0.5625), (1.0, 0.5)):
        forces = np.zeros((11, 2, 3))
        forces[:, 0] = sign * 20.0 * motion_W / np.linalg.norm(motion_W)
        pushing = Plan(times=plan.times, states=states, inputs=plan.inputs, contact_forces=forces,
                       normal_forces=plan.normal_forces, hand_positions=plan.hand_positions)
        for lead, expected in ((0.0, (0.5, 0.5)), (0.0625, (left, 0.5))):
            follower = PlanFollower(model, arm_lead_time=lead)
            context = follower.CreateDefaultContext()
            context.SetTime(0.5)
            follower.GetInputPort("plan").FixValue(context, AbstractValue.Make(pushing))
            follower.GetInputPort("x").FixValue(context, np.zeros(layout.STATE_SIZE))
            np.testing.assert_allclose(follower.GetOutputPort("desired_arm_positions").Eval(context),
                                       NOMINAL_ARM_POSITIONS + 0.1 + 0.2 * np.repeat(expected, 3), atol=1e-12)
            np.testing.assert_allclose(follower.GetOutputPort("desired_state").Eval(context)[D_POSITION], [1.25, 2.0])
            np.testing.assert_allclose(follower.GetOutputPort("contact_force").Eval(context), forces[5].ravel())
    with pytest.raises(ValueError, match="arm_lead_time"):
        PlanFollower(model, arm_lead_time=-0.01)


def test_the_lead_time_cancels_the_impedance_lag_of_a_moving_arm(model):
    """ArmController's impedance K (FK(q~) - FK(q)) - D J qdot on an arm moving at qdot along the plan
    (q = the plan's angles at t): with q~ the plan's at t (no lead) it holds the hand back by D J qdot
    (the damping towards zero velocity, 25 N s/m x about 0.3 m/s here: 7-9 N); with q~ the plan's at t +
    impedance_lead_time (D / K = 25 / 400 s) what is left is second order in the lead (FK's curvature),
    under a tenth of it. Independent of the follower: the torques from the arm controller's own law."""
    params = ArmControllerParams()
    lead = impedance_lead_time(params)
    assert lead == pytest.approx(25.0 / 400.0)
    assert impedance_lead_time(ArmControllerParams(stiffness=[0.0] * 3)) == 0.0
    k = model.arms
    q = NOMINAL_ARM_POSITIONS.copy()
    qdot = np.array([1.0, 0.5, -1.5] * 2)  # rad/s: the hands at about 0.3 m/s
    euler = np.zeros(3)
    none = np.zeros(6)  # no wall force, braking normal, reference shift or keep-out normal

    def hand_force(desired):  # the impedance's force on each hand, from its torques through J^-T
        torque = impedance_torques(q, qdot, desired, euler, none, none, none, none, np.array(params.stiffness, float),
                                   np.array(params.damping, float), k.axes, k.shoulder, k.elbow, k.wrist)
        forces = []
        for arm in range(2):
            joints = slice(3 * arm, 3 * arm + 3)
            _, J = srb_compiled.arm_in_body(k.axes[arm], k.shoulder[arm], k.elbow[arm], k.wrist[arm], q[joints])
            forces.append(np.linalg.solve(J.T, torque[joints]))
        return np.array(forces)

    lag = hand_force(q)  # no lead: the damping alone
    led = hand_force(q + lead * qdot)
    assert np.linalg.norm(lag, axis=1).min() > 5.0
    assert np.all(np.linalg.norm(led, axis=1) < 0.1 * np.linalg.norm(lag, axis=1))  # measured 5-6 %
