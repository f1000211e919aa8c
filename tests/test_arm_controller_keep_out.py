"""ArmController's obstacle keep-out: a hand's reference is moved out of a present obstacle grown by the
hand radius plus obstacle_margin, and a hand within the margin is not pushed towards it; before the
obstacle appears, and for walls, the impedance is eq. 23 as before. Hand-solved with the arms straight
down at the origin (tests/test_systems.py's cases: J^T e_x = (-0.56, 0, -0.28) on the left arm)."""

import math

import numpy as np
import pytest
from test_systems import _latch, _port_sizes, _state

from wallbounce.contact.geometry import BoxFootprint, Environment
from wallbounce.contact.params import ContactParams
from wallbounce.control.arm_controller import (
    ArmController,
    ArmControllerParams,
    hand_and_reference_in_world,
    hand_velocities_in_world,
)

NO_GRAVITY = ArmControllerParams(compensate_gravity=False)
HAND_RADIUS = 0.03  # m, the hand sphere's
APPEAR = 1.0  # s, the box's appear time
# The reference hand 0.28 sin 0.1 = 2.8 cm ahead of the straight left arm (elbow at -0.1 rad) and
# 0.28 (1 - cos 0.1) up, which gives no torque on the straight arm.
DESIRED = np.array([0.0, 0.0, -0.1, 0.0, 0.0, 0.0])
AHEAD = 0.28 * math.sin(0.1)
# J^T of a body-frame force along x on the straight left arm, and the impedance's push towards the
# reference with no obstacle: K 2.8 cm = 11.2 N forwards.
J_T_X = np.array([-0.56, 0.0, -0.28, 0.0, 0.0, 0.0])
FREE = 400.0 * AHEAD * J_T_X
# Both hands 5 mm off the box, each reference moved 5 mm behind its hand: 2 N back on both arms.
BACK = -2.0 * np.tile(J_T_X[:3], 2)


def _box_ahead_of_left_hand(shmoobot, gap, as_wall=False):
    """An Environment with a box whose near face is `gap` (m) ahead of the left hand's sphere, the arms
    straight down at the origin, 4 m across (in front of both hands): an obstacle appearing at APPEAR
    s, or (as_wall) the same box as a wall."""
    plant, instance, indices = shmoobot
    context = plant.CreateDefaultContext()
    plant.SetPositionsAndVelocities(context, _state(indices, arm_q=np.zeros(6)))
    hand = plant.EvalBodyPoseInWorld(context, plant.GetBodyByName("left_end_effector", instance)).translation()
    face = hand[0] + HAND_RADIUS + gap
    box = BoxFootprint.from_segment((face + 0.05, -2.0), (face + 0.05, 2.0), 0.1, 2.0)
    return Environment([box]) if as_wall else Environment([], [(box, APPEAR)])


def _controller(shmoobot, obstacles, time=APPEAR, per_command=False, desired=DESIRED, arm_v=None,
                base_v=(0, 0, 0, 0, 0), params=NO_GRAVITY):
    """A gravity-free ArmController (`params`) given `obstacles`, arms straight down (arm velocities
    `arm_v`), the robot moving at `base_v`, the desired angles `desired`, no planned force; its
    context at `time` (s)."""
    plant, instance, indices = shmoobot
    controller = ArmController(plant, instance, params, per_command=per_command, obstacles=obstacles)
    context = controller.CreateDefaultContext()
    context.SetTime(time)
    controller.get_plant_state_input_port().FixValue(context, _state(indices, arm_q=np.zeros(6), arm_v=arm_v,
                                                                     base_v=base_v))
    controller.get_desired_arm_positions_input_port().FixValue(context, desired)
    return controller, context


def _torque(controller, context):
    return controller.get_arm_torque_output_port().Eval(context)


def test_the_reference_inside_a_present_obstacle_is_moved_out_of_it(shmoobot):
    """The box's face 5 mm ahead of the left hand's sphere: the reference (2.8 cm ahead) is 7 mm from
    the face, inside the box grown by 3 + 1 cm, and moves 3.3 cm back to 4 cm off it, 5 mm behind the
    hand: the stiffness pulls the hand back from the box with 400 x 5 mm = 2 N, J^T (-2, 0, 0); with no
    obstacle it pushes it on with 11.2 N. The right hand, as far ahead, its reference on it (3.5 cm
    from the face), the same: its reference moves 5 mm back."""
    controller, context = _controller(shmoobot, _box_ahead_of_left_hand(shmoobot, 0.005))
    np.testing.assert_allclose(_torque(controller, context), BACK, atol=1e-9)
    free, free_context = _controller(shmoobot, None)
    np.testing.assert_allclose(_torque(free, free_context), FREE, atol=1e-9)
    shift, keep_out, pull = controller.keep_out(controller.get_plant_state_input_port().Eval(context), DESIRED,
                                                APPEAR)
    np.testing.assert_allclose(shift, [-(HAND_RADIUS + 0.01 - (HAND_RADIUS + 0.005 - AHEAD)), 0, 0, -0.005, 0, 0],
                               atol=1e-12)
    np.testing.assert_allclose(keep_out, [-1.0, 0, 0, -1.0, 0, 0], atol=1e-12)
    np.testing.assert_array_equal(pull, np.zeros(6))  # at rest: no braking


def test_the_same_box_pushes_as_before_until_it_appears_and_as_a_wall(shmoobot):
    """Before its appear time the obstacle is not there: the hand-solved 11.2 N push as with none; the
    same box as a wall (the hands push on walls) never moves the reference."""
    early, context = _controller(shmoobot, _box_ahead_of_left_hand(shmoobot, 0.005), time=APPEAR - 1e-3)
    np.testing.assert_allclose(_torque(early, context), FREE, atol=1e-9)
    wall, wall_context = _controller(shmoobot, _box_ahead_of_left_hand(shmoobot, 0.005, as_wall=True))
    np.testing.assert_allclose(_torque(wall, wall_context), FREE, atol=1e-9)


def test_a_hand_within_the_margin_is_not_pushed_towards_the_obstacle(shmoobot):
    """The left hand 5 mm off the box, its reference on it (desired = the straight arm), the elbow
    swinging it back at 0.5 rad/s (0.14 m/s away from the box): the reference moves 5 mm out (2 N back)
    and the damping, 25 x 0.14 = 3.5 N towards the box, would leave 1.5 N towards it: that component
    is dropped, no torque. 2 cm off the box (outside the margin) the reference stays and the damping
    pushes: J^T (3.5, 0, 0). The right arm, still, as in the case above (2 N back; none at 2 cm)."""
    arm_v = [0.0, 0.0, 0.5, 0.0, 0.0, 0.0]
    for gap, expected in ((0.005, np.concatenate([np.zeros(3), BACK[3:]])), (0.02, 25.0 * 0.14 * J_T_X)):
        controller, context = _controller(shmoobot, _box_ahead_of_left_hand(shmoobot, gap), desired=np.zeros(6),
                                          arm_v=arm_v)
        np.testing.assert_allclose(_torque(controller, context), expected, atol=1e-9)


# The wall braking's hand-solved parameters (tests/test_systems.py's SOFT): braking to 0.02 m/s at 4 m/s^2
# with 300 N s/m.
SOFT = ArmControllerParams(compensate_gravity=False, braking_speed=0.02, braking_deceleration=4.0,
                           braking_damping=300.0)


@pytest.mark.parametrize("speed, time, brake", [(0.5, APPEAR, 24.0), (0.3, APPEAR, 0.0), (-0.5, APPEAR, 0.0),
                                                (0.5, APPEAR - 1e-3, 0.0), (0.52, 2.0, 30.0)])
def test_a_hand_the_body_carries_towards_the_box_is_braked(shmoobot, speed, time, brake):
    """The robot rolling at `speed` (m/s, along x) with the arms still and straight (the reference on
    the hand: no impedance force), the box 2 cm ahead of the left hand's sphere (outside the margin):
    the hand's world velocity is the body's, and the walls' braking profile allows 0.02 + sqrt(2 x 4 x
    0.02) = 0.42 m/s there; the arm pulls the hand back with 300 N s/m times the excess, J^T (-F, 0, 0)
    = F (0.56, 0, 0.28): 24 N at 0.5 m/s, 30 N at 0.52 (1 s later), none at 0.3 (slower than the profile), none
    moving away from the box at 0.5, none before the box appears. The right hand, as far ahead of
    the body, the same."""
    controller, context = _controller(shmoobot, _box_ahead_of_left_hand(shmoobot, 0.02), time=time,
                                      desired=np.zeros(6), base_v=(speed, 0, 0, 0, 0), params=SOFT)
    np.testing.assert_allclose(_torque(controller, context), [0.56 * brake, 0.0, 0.28 * brake] * 2, atol=1e-9)
    if time >= APPEAR:
        _, keep_out, pull = controller.keep_out(controller.get_plant_state_input_port().Eval(context),
                                                np.zeros(6), time)
        np.testing.assert_allclose(pull, [-brake, 0, 0] * 2, atol=1e-9)  # along the box's normal, -x
        np.testing.assert_allclose(keep_out, [-1.0 if brake else 0.0, 0, 0] * 2, atol=1e-12)


def test_a_hand_swung_towards_the_box_is_braked_on_its_world_velocity(shmoobot):
    """The body at rest, the left elbow swinging the hand towards the box at -1.5 rad/s: the hand's
    velocity is 0.28 x 1.5 = 0.42 m/s forwards (and its damping 25 x 0.42 = 10.5 N back); 2 cm off
    the box the profile allows 0.42 m/s: no pull; with the body also rolling at 0.1 m/s, 0.52 m/s,
    0.1 above the profile: 30 N more back, J^T (-40.5, 0, 0)."""
    arm_v = [0.0, 0.0, -1.5, 0.0, 0.0, 0.0]
    for base_speed, back in ((0.0, 10.5), (0.05, 25.5)):
        controller, context = _controller(shmoobot, _box_ahead_of_left_hand(shmoobot, 0.02), desired=np.zeros(6),
                                          arm_v=arm_v, base_v=(base_speed, 0, 0, 0, 0), params=SOFT)
        np.testing.assert_allclose(_torque(controller, context), -back * J_T_X, atol=1e-9)


def test_the_impedance_does_not_push_a_braking_hand_towards_the_box(shmoobot):
    """The reference 2.8 cm ahead of the left hand (DESIRED), the box 2 cm ahead of its sphere: the
    reference, 2.2 cm from the face, moves to 4 cm off it, 1 cm ahead of the hand, and the impedance
    pulls the hand on with 400 x 1 cm = 4 N, J^T (4, 0, 0), at rest (the right hand's reference, on
    it 5 cm from the face, stays: no torque). Rolling at 0.5 m/s (braking) the push towards the box
    is dropped: the torque is the 24 N braking alone, on both arms."""
    for speed, expected in ((0.0, 4.0 * J_T_X),
                            (0.5, -24.0 * np.tile(J_T_X[:3], 2))):
        controller, context = _controller(shmoobot, _box_ahead_of_left_hand(shmoobot, 0.02),
                                          base_v=(speed, 0, 0, 0, 0), params=SOFT)
        np.testing.assert_allclose(_torque(controller, context), expected, atol=1e-9)


def test_keep_out_is_the_same_on_both_clocks_and_keeps_the_ports(shmoobot):
    """No state: the periodic and per_command controllers give the same torque at each time, before and
    after the box appears, and have the ports and discrete state of a controller without it."""
    obstacles = _box_ahead_of_left_hand(shmoobot, 0.005)
    for time, expected in ((0.5, FREE), (APPEAR, BACK), (3.0, BACK)):
        periodic, context = _controller(shmoobot, obstacles, time)
        per_command, command_context = _controller(shmoobot, obstacles, time, per_command=True)
        _latch(per_command, command_context)
        for system, c in ((periodic, context), (per_command, command_context)):
            np.testing.assert_allclose(_torque(system, c), expected, atol=1e-9)
            plain, plain_context = _controller(shmoobot, None, time, per_command=system.per_command)
            assert _port_sizes(system) == _port_sizes(plain)
            assert c.num_discrete_state_groups() == plain_context.num_discrete_state_groups()


def test_a_non_finite_state_near_an_obstacle_gives_zero_torque(shmoobot):
    _, _, indices = shmoobot
    controller, context = _controller(shmoobot, _box_ahead_of_left_hand(shmoobot, 0.005))
    state = _state(indices, arm_q=np.zeros(6))
    state[indices.base_q[0]] = np.nan
    controller.get_plant_state_input_port().FixValue(context, state)
    np.testing.assert_array_equal(_torque(controller, context), np.zeros(6))
    assert controller.guard.count == 1


def test_the_margin_is_the_mpcs_hand_clearance():
    """The arm aims the reference where both MPCs plan the hands: hand_clearance off every obstacle."""
    assert ArmControllerParams().obstacle_margin == ContactParams().hand_clearance


@pytest.mark.parametrize("seed", range(3))
def test_hand_and_reference_in_world_match_the_plant(shmoobot, seed):
    """The compiled world positions against the plant's end-effector poses, at a random pose (ball
    anywhere, yawed, leaning, arms anywhere): the hands at q, the references at q~ (the plant at q~)."""
    plant, instance, indices = shmoobot
    rng = np.random.default_rng(seed)
    base_q = (*rng.uniform(-2, 2, 2), rng.uniform(-math.pi, math.pi), *rng.uniform(-0.3, 0.3, 2))
    arm_q, desired = rng.uniform(-1.5, 1.5, 6), rng.uniform(-1.5, 1.5, 6)
    controller = ArmController(plant, instance, NO_GRAVITY)
    arms = controller._arms
    points = hand_and_reference_in_world(arm_q, desired, np.array(base_q[2:]), np.array(base_q[:2]),
                                         indices.ball_radius, arms.axes, arms.shoulder, arms.elbow, arms.wrist)
    context = plant.CreateDefaultContext()
    for rows, angles in (((0, 1), arm_q), ((2, 3), desired)):
        plant.SetPositionsAndVelocities(context, _state(indices, base_q=base_q, arm_q=angles))
        for row, name in zip(rows, ("left_end_effector", "right_end_effector")):
            expected = plant.EvalBodyPoseInWorld(context, plant.GetBodyByName(name, instance)).translation()
            np.testing.assert_allclose(points[row], expected, atol=1e-12)


@pytest.mark.parametrize("seed", range(3))
def test_hand_velocities_in_world_match_the_plant(shmoobot, seed):
    """The compiled hand velocities against the plant's end-effector spatial velocities, at a random
    state (ball anywhere and rolling, yawed, leaning and turning, arms anywhere and swinging)."""
    plant, instance, indices = shmoobot
    rng = np.random.default_rng(seed)
    base_q = (*rng.uniform(-2, 2, 2), rng.uniform(-math.pi, math.pi), *rng.uniform(-0.3, 0.3, 2))
    base_v, arm_q, arm_v = rng.uniform(-1, 1, 5), rng.uniform(-1.5, 1.5, 6), rng.uniform(-2, 2, 6)
    arms = ArmController(plant, instance, NO_GRAVITY)._arms
    velocities = hand_velocities_in_world(arm_q, arm_v, np.array(base_q[2:]), base_v[2:], base_v[:2], arms.axes,
                                          arms.shoulder, arms.elbow, arms.wrist)
    context = plant.CreateDefaultContext()
    plant.SetPositionsAndVelocities(context, _state(indices, base_q=base_q, arm_q=arm_q, base_v=base_v, arm_v=arm_v))
    for row, name in enumerate(("left_end_effector", "right_end_effector")):
        expected = plant.EvalBodySpatialVelocityInWorld(context, plant.GetBodyByName(name, instance)).translational()
        np.testing.assert_allclose(velocities[row], expected, atol=1e-12)


def test_a_convex_mesh_obstacle_is_refused_and_a_convex_mesh_wall_is_not(shmoobot, tmp_path):
    """The keep-out's distance is compiled for the primitives only: a convex-mesh obstacle raises at
    construction (not a silent hand pushed into it); a convex-mesh wall is no obstacle."""
    from test_shapes import CUBE_OBJ

    from wallbounce.contact.geometry import ContactShape

    plant, instance, _ = shmoobot
    mesh = tmp_path / "cube.obj"
    mesh.write_text(CUBE_OBJ)
    cube = ContactShape("convex", (0.2,), (2.0, 0.0, 0.2), mesh=str(mesh))
    with pytest.raises(ValueError, match="convex mesh"):
        ArmController(plant, instance, NO_GRAVITY, obstacles=Environment([], [(cube, 0.0)]))
    box = BoxFootprint.from_segment((3.0, -1.0), (3.0, 1.0), 0.1, 1.0)
    ArmController(plant, instance, NO_GRAVITY, obstacles=Environment([cube], [(box, 0.0)]))
