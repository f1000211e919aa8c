"""Issue 21's scenarios in closed loop against the MultibodyPlant: the shove towards a wall leaning 20
degrees back, the shove towards a table's top edge, and the turn out of a corridor round a pillar (its
world an SDFormat file), against its ball-drive baseline. No run falls or sinks a contact 1 cm deep,
and with arm contacts the turn is tighter than the ball drive alone can make it."""

import numpy as np
import pytest

from wallbounce.sim.scenario import DIAGRAMS_DIR, load_scenario
from wallbounce.sim.simulation import ScenarioRun

pytestmark = pytest.mark.slow  # four bi-level runs of 2 s each

# Long enough for each run's point: the shoves (0.5 to 0.8 s) and the push-offs after them, and the
# turn's braking (its furthest point along +x is passed before the run ends, which the test checks; the
# goal is reached near 3 s).
DURATION = 2.0
MAX_PENETRATION = 0.01  # m
MAX_LEAN_DEG = 20.0  # from here on the robot is falling (sim.scenario.FALLEN_LEAN_DEG)
# Issue 19's soft touch-downs: every plant step's hand contact force (N) and each touch-down's normal
# speed (m/s), from the run's contact monitor (sim.contact_monitor).
MAX_HAND_FORCE, MAX_TOUCH_DOWN_SPEED = 250.0, 0.2


def _run(name: str, arm_contacts: bool = True):
    scenario = load_scenario(DIAGRAMS_DIR / f"{name}.yaml")
    scenario.duration = DURATION
    scenario.visualization.meshcat = False
    scenario.arm_contacts = arm_contacts
    run = ScenarioRun(scenario)
    return run.run(), run.signals()


@pytest.fixture(scope="module")
def runs():
    """Each scenario with arm contacts and the pillar turn without: (summary, signals) by label."""
    return {"leaning_wall": _run("leaning_wall"), "table_edge": _run("table_edge"),
            "pillar_turn": _run("pillar_turn"), "pillar_turn_ball_drive": _run("pillar_turn", arm_contacts=False)}


@pytest.mark.parametrize("label, surface", [
    ("leaning_wall", "leaning_wall"), ("table_edge", "table_top"), ("pillar_turn", "corridor::walls::pillar")])
def test_pushes_off_its_surface_without_falling_or_penetrating(runs, label, surface):
    summary, signals = runs[label]
    assert not summary.fell and summary.max_lean_deg < MAX_LEAN_DEG, label
    assert np.nanmax(signals["max_penetration"]) < MAX_PENETRATION, label
    # A hand pushed on the scenario's surface: the largest contact was a hand's on it, and it was asked for.
    pair = summary.max_contact_force_pair
    assert surface in pair and any("end_effector" in name for name in pair), pair
    assert summary.max_commanded_hand_force > 10.0


def test_the_pillar_turn_is_tighter_and_more_upright_with_arm_contacts(runs):
    """The braking is the planned push, which a soft touch-down keeps when the hand slows over its last
    centimetres only (contact.touch_down_deceleration; at 4 m/s^2 the turn ran 0.31 m past its line)."""
    (arms, arm_signals), (drive, drive_signals) = runs["pillar_turn"], runs["pillar_turn_ball_drive"]
    assert not drive.fell and np.nanmax(drive_signals["max_penetration"]) < MAX_PENETRATION
    goal_x = load_scenario(DIAGRAMS_DIR / "pillar_turn.yaml").goal_position()[0]  # the turn's line
    overshoot = {label: signals["base_position"][:, 0].max() - goal_x
                 for label, signals in (("arms", arm_signals), ("drive", drive_signals))}
    # Pushing off the pillar brakes the robot: it runs on past the turn's line by well under the ball
    # drive's distance, and brakes without the ball drive's lean back.
    assert overshoot["arms"] < 0.7 * overshoot["drive"], overshoot
    assert arms.max_lean_deg < 0.6 * drive.max_lean_deg, (arms.max_lean_deg, drive.max_lean_deg)
    # Both turn: by the end of the run each is heading for the goal (-y), the braking done.
    for signals in (arm_signals, drive_signals):
        assert signals["base_velocity"][-1, 1] < -0.2
        assert signals["base_position"][-1, 0] < signals["base_position"][:, 0].max()


@pytest.mark.parametrize("label, surface", [("pillar_turn", "corridor::walls::pillar"), ("leaning_wall", "leaning_wall"),
                                            ("table_edge", "table_top")])
def test_soft_touch_downs_meet_the_surface_softly_and_keep_the_body_clear(runs, label, surface):
    """Issue 19's bounds (the soft touch-downs are on by default): every touch-down at most MAX_TOUCH_DOWN_SPEED and
    no plant step's hand force above MAX_HAND_FORCE (struck, 1.35 kN at the pillar, 1.6 kN on the
    leaning wall), the hand's the largest contact (the leaning wall's column had met the wall with
    231 N when the braking was lost), no fall, no contact 1 cm deep."""
    summary, signals = runs[label]
    assert not summary.fell and summary.max_lean_deg < MAX_LEAN_DEG, label
    assert np.nanmax(signals["max_penetration"]) < MAX_PENETRATION, label
    pair = summary.max_contact_force_pair
    assert surface in pair and any("end_effector" in name for name in pair), pair
    assert summary.touch_downs, label
    assert summary.max_step_hand_force <= MAX_HAND_FORCE, (label, summary.max_step_hand_force)
    assert summary.max_touch_down_speed <= MAX_TOUCH_DOWN_SPEED, (label, summary.max_touch_down_speed)
