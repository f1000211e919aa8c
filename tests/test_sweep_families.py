"""The scenario families of issue 19 (wallbounce/diagrams/sweeps/, paired, each with a twin under model
mismatch and estimate noise): every file runs its first pair, both ways, to a paired report; and the
success-region figure (scripts/fig7_success_region.py) from a table."""

import json
import sys
from pathlib import Path

import pytest
from sweep_helpers import scripted_obstacle_trial

from wallbounce.sim.scenario import DIAGRAMS_DIR, load_scenario
from wallbounce.sweep import LocalExecutor, apply_parameters, load_sweep, read_rows, run_sweep, summarize

FAMILIES = ("obstacle_appearing", "shove_directions", "wall_braking", "corridor", "wall_angles")
# The obstacle family narrowed to where the arms help (Fig. 7), without twins. Not
# obstacle_appearing_fast: its first pair falls both ways and its arm run takes minutes of relaxed
# ticks (tests/test_sweep_spec.py loads it, as every sweep file; its sweep ran it 40 times).
FILES = [f"{family}{twin}" for family in FAMILIES for twin in ("", "_mismatch")] + [
    "obstacle_appearing_close", "obstacle_appearing_edge", "obstacle_appearing_near"]


@pytest.mark.slow
@pytest.mark.parametrize("name", FILES)
def test_the_first_pair_of_each_family_runs_both_ways(tmp_path, name):
    sweep = load_sweep(DIAGRAMS_DIR / "sweeps" / f"{name}.yaml")
    outcome = run_sweep(sweep, tmp_path, LocalExecutor(1), trials=2, progress=False)
    assert sorted(outcome.ran) == [0, 1]
    rows = sorted(read_rows(tmp_path), key=lambda row: row["trial"])
    for row in rows:
        assert row["traceback"] is None, row["failure"]  # simulated, not raised
        assert row["mpc"]["hybrid_mpc"]["ticks"] > 0 and row["mpc"]["contact_implicit_mpc"]["ticks"] > 0
    assert [row["params"]["arm_contacts"] for row in rows] == [True, False]
    paired = summarize(rows)["paired"]
    assert paired["complete_pairs"] == 1
    assert paired["both_survived"] + paired["only_arm_contacts_survived"] + paired["only_ball_drive_survived"] \
        + paired["neither_survived"] == 1


def _figure_script():
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "scripts"))
    import fig7_success_region

    return fig7_success_region


def test_the_time_to_the_obstacle_is_its_distance_over_the_speed_once_cruising():
    script = _figure_script()
    sweep = load_sweep(DIAGRAMS_DIR / "sweeps" / "obstacle_appearing.yaml")
    # 0.5 m/s reached after 1 s at 0.5 m/s^2; at 1.5 s the box appears 0.6 m ahead: 1.2 s to go.
    scenario = apply_parameters(sweep.base_scenario(), {"planner_speed": 0.5, "obstacle_appear_time": 1.5,
                                                        "obstacle_distance": 0.6})
    assert script.time_to_obstacle(scenario) == pytest.approx(1.2, abs=0.01)


def test_the_success_region_figure_and_its_example_come_from_the_table(tmp_path, monkeypatch):
    script = _figure_script()
    sweep_file = DIAGRAMS_DIR / "sweeps" / "obstacle_appearing.yaml"
    table, figures = tmp_path / "table", tmp_path / "figures"
    run_sweep(load_sweep(sweep_file), table, LocalExecutor(1), trials=12, progress=False,
              trial_function=scripted_obstacle_trial)
    monkeypatch.setattr(sys, "argv", ["fig7", "--table", str(table), "--output-dir", str(figures)])
    assert script.main() == 0
    numbers = json.loads((figures / "fig7_success_region.json").read_text())
    rows = {row["trial"]: row for row in read_rows(table)}
    hits = sorted(k for k in range(6) if not rows[2 * k + 1]["success"])
    assert hits and numbers["paired"]["pairs_only_arm_contacts_survived"] == hits
    assert numbers["example_pair"] == max(hits)  # the arms asked most of the wall (40 N + pair)
    assert (figures / "fig7_success_region.png").read_bytes()[:4] == b"\x89PNG"
    example = load_scenario(figures / "fig7_example.yaml")
    assert example.arm_contacts and example.obstacles[0].appear_time == rows[2 * max(hits)]["params"]["obstacle_appear_time"]


def test_the_family_table_reads_the_paired_counts_and_the_verdict(tmp_path, capsys):
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "scripts"))
    import sweep_family_table

    # 8 pairs only the arms survived, 2 both, 1 neither: p = 2 / 2^8; 22 trials in 11 minutes.
    outcomes = [(True, False)] * 8 + [(True, True)] * 2 + [(False, False)]
    rows = []
    for k, (arms, ball) in enumerate(outcomes):
        for arm_contacts, success in ((True, arms), (False, ball)):
            trial = 2 * k + (not arm_contacts)
            rows.append({"trial": trial, "params": {"pair": k, "arm_contacts": arm_contacts}, "success": success,
                         "failure": None if success else "fell", "max_lean_deg": 1.0,
                         "run": {"started_at": 30.0 * trial, "finished_at": 30.0 * trial + 30.0, "wall_time": 30.0}})
    (tmp_path / "fam").mkdir()
    (tmp_path / "fam" / "summary.json").write_text(json.dumps(summarize(rows)))
    assert sweep_family_table.main([str(tmp_path / "fam")]) == 0
    line = capsys.readouterr().out.splitlines()[-1]
    assert line.startswith("| fam | 11 | 10/11 (") and "| 2/11 (" in line
    assert "| 8 | 0 | 0.00781 | arm contacts better | 2.00 |" in line
