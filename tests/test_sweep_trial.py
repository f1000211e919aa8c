"""One trial (wallbounce.sweep.trial): parameters applied to the scenario, the row's outcome and
failure reasons, and an exception recorded with its reason and traceback."""

import dataclasses
import math

import numpy as np
import pytest
from sweep_helpers import BASE, SHORT_SWEEP

from wallbounce.contact.geometry import Environment
from wallbounce.sim.scenario import DIAGRAMS_DIR, load_scenario
from wallbounce.sweep import TrialTask, apply_parameters, parse_sweep, run_trial, trial_tasks
from wallbounce.sweep.spec import SuccessCriteria


def test_parameters_land_where_they_say():
    base = load_scenario(BASE)  # wall face 0.5 m ahead (+x), a 60 N push at 0.5 s
    s = apply_parameters(base, {
        "push_magnitude": 90.0, "push_direction_deg": 10.0, "push_start": 0.4, "push_duration": 0.2,
        "wall_distance": 0.7, "contact_f_max": 40.0, "contact_alpha": 20.0, "contact_beta": 0.02,
        "contact_mu": 0.5, "body_mass_offset": -0.04, "body_com_offset_y": 0.01,
        "estimate_position_noise": 0.001, "estimate_velocity_noise": 0.02, "estimate_noise_seed": 5,
        "arm_contacts": False})
    push = s.pushes[0]
    assert (push.magnitude, push.direction_deg, push.start, push.duration) == (90.0, 10.0, 0.4, 0.2)
    assert s.walls[0].start == pytest.approx([0.75, -1.5]) and s.walls[0].end == pytest.approx([0.75, 1.5])
    assert (s.contact.f_max, s.contact.alpha, s.contact.beta, s.contact.mu) == (40.0, 20.0, 0.02, 0.5)
    assert s.plant_error.body_mass_offset == -0.04 and s.plant_error.body_com_offset == [0.0, 0.01, 0.0]
    noise = s.estimate_noise
    assert (noise.position_std, noise.velocity_std, noise.seed) == (0.001, 0.02, 5)
    assert s.arm_contacts is False
    assert base.pushes[0].magnitude == 60.0 and base.walls[0].start == [0.55, -1.5]  # a copy
    untouched = apply_parameters(base, {})
    assert untouched.walls[0].start == base.walls[0].start and untouched.contact == base.contact


def test_wall_angle_turns_the_wall_about_the_robot_keeping_its_distance():
    base = load_scenario(BASE)
    s = apply_parameters(base, {"wall_distance": 0.6, "wall_angle_deg": 30.0})
    start, end = np.array(s.walls[0].start), np.array(s.walls[0].end)
    along = (end - start) / np.linalg.norm(end - start)
    normal = np.array([-along[1], along[0]])
    centre_line = abs(start @ normal)  # the robot starts at the origin
    assert centre_line - 0.5 * s.walls[0].thickness == pytest.approx(0.6)
    assert math.degrees(math.atan2(normal[1], normal[0])) % 180 == pytest.approx(30.0)


def test_the_obstacle_lands_its_distance_ahead_of_where_the_planner_puts_the_robot():
    base = load_scenario(DIAGRAMS_DIR / "obstacle_avoidance.yaml")  # start (0, 0), goal (3, 0), 0.5 m/s^2
    s = apply_parameters(base, {"planner_speed": 0.6, "obstacle_appear_time": 1.5, "obstacle_distance": 0.5,
                                "obstacle_lateral": -0.1, "obstacle_length": 0.3, "obstacle_width": 0.6})
    # By hand: 1.2 s to reach 0.6 m/s (0.36 m), then 0.3 s at 0.6 m/s (0.18 m): 0.54 m at 1.5 s; the
    # near face 0.5 m on, the centre half the length further (the planner's profile is sampled every
    # centimetre of arc length).
    box = s.obstacles[0]
    assert box.center == pytest.approx([0.54 + 0.5 + 0.15, -0.1], abs=3e-3)
    assert box.size[:2] == [0.3, 0.6] and box.appear_time == 1.5 and box.yaw_deg == 0.0
    assert s.planner.speed == 0.6 and base.planner.speed == 0.5 and base.obstacles[0].center == [1.6, 0.0]
    # Along a diagonal path the box turns to face along it, the lateral offset to the path's left.
    base.goal.position = [3.0, 3.0]
    s = apply_parameters(base, {"obstacle_appear_time": 0.0, "obstacle_distance": 1.0, "obstacle_lateral": 0.2})
    box = s.obstacles[0]
    ahead, left = np.array([1.0, 1.0]) / math.sqrt(2), np.array([-1.0, 1.0]) / math.sqrt(2)
    assert box.yaw_deg == pytest.approx(45.0)
    assert box.center == pytest.approx((1.0 + 0.15) * ahead + 0.2 * left)  # length 0.3 kept


def test_the_second_wall_the_start_speed_and_the_yaws_land_where_they_say():
    base = load_scenario(DIAGRAMS_DIR / "contact_model.yaml")  # heading +x at 0.6 m/s
    s = apply_parameters(base, {"initial_speed": 0.9, "robot_yaw_deg": 30.0})
    assert s.initial.velocity == pytest.approx([0.9, 0.0])
    assert (s.initial.yaw_deg, s.goal.yaw_deg) == (30.0, 30.0)
    base.walls.append(dataclasses.replace(base.walls[0], name="back", start=[-0.75, -1.5], end=[-0.75, 1.5]))
    s = apply_parameters(base, {"wall_distance": 0.6, "other_wall_distance": 0.4})
    assert s.walls[0].start == pytest.approx([0.65, -1.5]) and s.walls[1].end == pytest.approx([-0.45, 1.5])


def test_turning_the_scene_keeps_every_distance_and_angle_relative_to_the_robot():
    base = load_scenario(DIAGRAMS_DIR / "obstacle_avoidance.yaml")
    base.initial.position, base.initial.velocity = [0.5, -0.2], [0.3, 0.1]
    base.goal.position = [3.5, -0.2]
    base.obstacles[0].center = [2.1, -0.2]
    base.pushes = [load_scenario(BASE).pushes[0]]
    s = apply_parameters(base, {"scene_yaw_deg": 90.0})
    robot = np.array([0.5, -0.2])
    # By hand, a quarter turn about the robot: (x, y) -> robot + (-(y - y0), x - x0).
    assert s.walls[0].start == pytest.approx([0.5 - 0.58, -0.2 - 1.5])
    assert s.walls[0].end == pytest.approx([0.5 - 0.58, -0.2 + 4.5])
    assert s.obstacles[0].center == pytest.approx([0.5, -0.2 + 1.6]) and s.obstacles[0].yaw_deg == 90.0
    assert s.goal.position == pytest.approx([0.5, -0.2 + 3.0]) and s.goal.yaw_deg == 90.0
    assert s.initial.velocity == pytest.approx([-0.1, 0.3]) and s.initial.yaw_deg == 90.0
    assert s.pushes[0].direction_deg == 90.0 and s.initial.position == [0.5, -0.2]
    turned = apply_parameters(base, {"scene_yaw_deg": -137.0})
    point = np.array([[*robot, 0.5]])
    for before, after in zip(base.walls + base.obstacles, turned.walls + turned.obstacles):
        distance = Environment([before.footprint()]).signed_distance(point)
        assert Environment([after.footprint()]).signed_distance(point) == pytest.approx(distance)


def test_a_scene_turned_a_quarter_turn_runs_as_the_untouched_one():
    # The balance controller shoved into the wall; the same run with the world turned by -90 and 180
    # deg. Quarter turns only: the body controller clips the ball torque per world axis (a square
    # limit), so other turns saturate differently once the shove drives the torque to its limit.
    vary = "  push_start: {value: 0.1}\n  push_magnitude: {value: 120}\n"
    rows = {angle: short_trial(vary + f"  scene_yaw_deg: {{value: {angle}}}\n", duration=1.2, return_delay=0.5)
            for angle in (0.0, -90.0, 180.0)}
    assert rows[0.0]["max_body_penetration"] > 0  # the column met the wall: the turn reached the contact too
    for angle in (-90.0, 180.0):
        for key in ("max_lean_deg", "return_distance", "max_body_penetration"):
            assert rows[angle][key] == pytest.approx(rows[0.0][key], rel=1e-6), key
        assert rows[angle]["min_wall_distance"] == pytest.approx(rows[0.0]["min_wall_distance"], rel=1e-6)
        turn = math.radians(angle)
        rotation = np.array([[math.cos(turn), -math.sin(turn)], [math.sin(turn), math.cos(turn)]])
        assert rows[angle]["final_position"] == pytest.approx(rotation @ rows[0.0]["final_position"], abs=1e-6)


def _task(text: str, trial: int = 0, **success) -> TrialTask:
    sweep = parse_sweep(text, "s.yaml")
    (task,) = trial_tasks(sweep, [trial])
    task.success = SuccessCriteria(**{**vars(task.success), **success})
    return task


def short_trial(vary: str, duration: float = 1.0, controller: str = "balance", **success):
    text = (f"scenario: {BASE}\noverrides: {{controller: {controller}, duration: {duration}, latency: 0.02}}\n"
            f"vary:\n{vary}")
    return run_trial(_task(text, **success))


def test_a_gentle_push_survives_and_returns():
    row = short_trial("  push_start: {value: 0.1}\n  push_magnitude: {value: 20}\n", duration=1.5,
                      return_delay=0.8)
    assert row["success"] and row["failure"] is None and row["traceback"] is None
    assert not row["fell"] and not row["hit_wall"] and not row["body_touched_wall"]
    assert row["not_returned"] is False and row["return_distance"] < 0.1
    assert 0 < row["max_lean_deg"] < 20
    assert 0.2 < row["min_wall_distance"]["ball"] < 0.5  # pushed towards the wall face at 0.5 m
    assert row["mpc"] == {} and row["run"]["solve_time"] == {}  # balance controller: no MPC
    assert row["run"]["wall_time"] > 0 and row["params"] == {"push_start": 0.1, "push_magnitude": 20.0}


def test_a_hard_shove_away_from_any_wall_is_a_fall():
    row = short_trial("  push_start: {value: 0.1}\n  push_magnitude: {value: 400}\n"
                      "  push_direction_deg: {value: 180}\n", duration=2.0, return_delay=0.5)
    assert not row["success"] and row["failure"] == "fell"
    assert row["fell"] and 0.1 < row["fell_at"] < 2.0 and row["max_lean_deg"] > 20
    assert row["not_returned"] is True and not row["hit_wall"]


def test_the_column_meeting_the_wall_is_hit_wall_at_zero_tolerance():
    # The balance controller takes a 120 N shove on the column against the wall (it leans on it);
    # with no penetration tolerated that is a hit, and it comes before any fall. (At 150 N the
    # column strikes the wall: 58 kN in a plant step, an impossible contact.)
    vary = "  push_start: {value: 0.1}\n  push_magnitude: {value: 120}\n"
    strict = short_trial(vary, max_wall_penetration=0.0)
    assert strict["body_touched_wall"] and strict["max_body_penetration"] > 0
    assert strict["failure"] == "hit_wall" and strict["hit_wall_at"] > 0.1
    lenient = short_trial(vary, max_wall_penetration=0.05)
    assert lenient["body_touched_wall"] and lenient["failure"] != "hit_wall"


def test_a_trial_that_raises_is_a_row_with_reason_and_traceback():
    # The wall moved onto the robot: the trial's scenario is invalid, which the trial reports.
    row = short_trial("  wall_distance: {value: 0.01}\n")
    assert row["success"] is False
    assert row["failure"].startswith("exception: ScenarioError: trial 0: initial.position: ")
    assert "Traceback (most recent call last)" in row["traceback"] and "ScenarioError" in row["traceback"]
    assert row["run"]["wall_time"] > 0


def test_a_short_bilevel_trial_reports_solve_times_and_counters():
    row = short_trial("  push_magnitude: {value: 10}\n", duration=0.3, controller="bilevel")
    assert row["failure"] is None, row["traceback"]
    assert set(row["mpc"]) == {"contact_implicit_mpc", "hybrid_mpc"}
    hybrid = row["mpc"]["hybrid_mpc"]
    # The initialization solve and one every 5 ms from 5 ms to 295 ms (the one at 0.3 s would take
    # effect in the step after the run ends).
    assert hybrid["ticks"] == 60
    assert 0 <= hybrid["failures"] <= hybrid["ticks"] and 0 <= hybrid["relaxed"] <= hybrid["ticks"]
    # Every plant step's hand contact maxima (sim.contact_monitor): no wall reached in 0.3 s.
    assert row["max_step_hand_force"] == 0.0 and row["max_touch_down_speed"] == 0.0
    times = row["run"]["solve_time"]["hybrid_mpc"]
    assert times["count"] == hybrid["ticks"] and 0 < times["median"] <= times["max"]


def test_the_same_task_gives_the_same_row():
    sweep = parse_sweep(SHORT_SWEEP, "s.yaml")
    (task,) = trial_tasks(sweep, [1])
    first, second = run_trial(task), run_trial(task)
    first.pop("run"), second.pop("run")
    assert first == second


def test_rows_are_plain_json_even_from_a_blown_up_run():
    from wallbounce.sweep.trial import _plain

    row = _plain({"a": np.float64(np.nan), "b": [np.int64(3), np.bool_(True), math.inf], "c": {"d": 1.5}})
    assert row == {"a": None, "b": [3, True, None], "c": {"d": 1.5}}
    assert type(row["b"][0]) is int and type(row["b"][1]) is bool
