"""Runs that are physically impossible fail: a contact deeper than PENETRATION_LIMIT or stronger than
CONTACT_FORCE_LIMIT (wallbounce.sim.summary) marks the run failed in summary.json, in the exit status
of `wallbounce run` and in a sweep's row, naming the contact pair."""

import json

import numpy as np
import pytest

from wallbounce import cli
from wallbounce.sim.scenario import DIAGRAMS_DIR
from wallbounce.sim.summary import CONTACT_FORCE_LIMIT, PENETRATION_LIMIT, first_impossible_contact
from wallbounce.sweep.spec import SuccessCriteria
from wallbounce.sweep.trial import IMPOSSIBLE_CONTACT, TrialTask, run_trial

# A box appears where the robot stands: the column is inside it.
BOX_ON_THE_ROBOT = """name: box_on_the_robot
duration: 0.2
controller: balance
obstacles: [{name: dropped_box, center: [0.0, 0.0], size: [0.4, 0.4, 0.6], appear_time: 0.1}]
visualization: {meshcat: false}
"""


def _run(tmp_path, text: str):
    scenario = tmp_path / "scenario.yaml"
    scenario.write_text(text)
    status = cli.main(["run", str(scenario), "--output", str(tmp_path / "out"), "--no-meshcat"])
    return status, json.loads((tmp_path / "out" / "summary.json").read_text())


def test_a_box_appearing_on_the_robot_fails_the_run(tmp_path, capsys):
    status, summary = _run(tmp_path, BOX_ON_THE_ROBOT)
    assert status == 1
    assert summary["failed"] and not summary["fell"]
    impossible = summary["impossible_contact"]
    assert sorted(impossible["pair"]) == ["dropped_box", "shmoobot::column_collision"]
    assert impossible["time"] == pytest.approx(0.1) and impossible["penetration"] > PENETRATION_LIMIT
    assert "dropped_box and shmoobot::column_collision" in capsys.readouterr().out


def test_a_500_newton_shove_into_the_wall_under_the_balance_controller_fails(tmp_path):
    """The balance controller leans 16 degrees (no fall) but drives the column into the wall: an
    impact of a plant step or two, which the 5 ms samples miss and the per-step monitor catches."""
    text = (DIAGRAMS_DIR / "disturbance_rejection.yaml").read_text()
    text = text.replace("controller: bilevel", "controller: balance").replace("magnitude: 60.0", "magnitude: 500.0")
    status, summary = _run(tmp_path, text.replace("duration: 4.0", "duration: 1.0"))
    assert status == 1 and summary["failed"] and not summary["fell"]
    impossible = summary["impossible_contact"]
    assert sorted(impossible["pair"]) == ["front_wall", "shmoobot::column_collision"]
    assert impossible["force"] > CONTACT_FORCE_LIMIT


def test_a_sweep_row_with_an_impossible_contact_is_a_failure_naming_the_pair():
    row = run_trial(TrialTask(trial=0, base_yaml=BOX_ON_THE_ROBOT, source="box", params={},
                              success=SuccessCriteria()))
    assert row["success"] is False and row["failure"] == IMPOSSIBLE_CONTACT, row.get("traceback")
    assert sorted(row["impossible_contact"]["pair"]) == ["dropped_box", "shmoobot::column_collision"]


def _signals(force, depth):
    n = len(force)
    return {"time": 0.005 * np.arange(n), "max_contact_force": np.array(force, float),
            "max_penetration": np.array(depth, float), "max_force_pair": np.full(n, 1),
            "deepest_pair": np.full(n, 0), "contact_pairs": np.array(["a|b", "c|d"])}


def test_the_first_sample_beyond_either_bound_names_its_pair():
    assert first_impossible_contact(_signals([10.0, CONTACT_FORCE_LIMIT], [0.0, PENETRATION_LIMIT])) is None
    strong = first_impossible_contact(_signals([10.0, 2 * CONTACT_FORCE_LIMIT, 1e9], [0.0, 0.001, 1.0]))
    assert strong["time"] == pytest.approx(0.005) and strong["pair"] == ["c", "d"]
    assert strong["bound"].startswith("contact force")
    deep = first_impossible_contact(_signals([10.0, 10.0], [0.0, 2 * PENETRATION_LIMIT]))
    assert deep["pair"] == ["a", "b"] and deep["bound"].startswith("penetration")


class _Steps:
    """A ContactMonitor's record of the first step over the force limit, as summarize reads it."""

    def __init__(self, first_over_limit):
        self.first_over_limit = first_over_limit


def test_a_step_over_the_force_limit_between_samples_is_impossible_too():
    calm = _signals([10.0, 10.0, 10.0], [0.0, 0.0, 0.0])
    step = {"time": 0.0063, "pair": "c|d", "force": 3 * CONTACT_FORCE_LIMIT}
    impossible = first_impossible_contact(calm, _Steps(step))
    assert impossible["time"] == 0.0063 and impossible["pair"] == ["c", "d"]
    assert impossible["force"] == 3 * CONTACT_FORCE_LIMIT and np.isnan(impossible["penetration"])
    assert first_impossible_contact(calm, _Steps(None)) is None
    # Whichever comes first: a sample over a bound before the step's impact is the one named.
    deep = _signals([10.0, 10.0, 10.0], [0.0, 2 * PENETRATION_LIMIT, 0.0])
    assert first_impossible_contact(deep, _Steps(step))["bound"].startswith("penetration")
    late = _signals([10.0, 10.0, 10.0, 10.0], [0.0, 0.0, 0.0, 2 * PENETRATION_LIMIT])
    assert first_impossible_contact(late, _Steps(step))["time"] == 0.0063
