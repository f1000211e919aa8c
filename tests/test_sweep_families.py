"""The scenario families of issue 19 (wallbounce/diagrams/sweeps/, paired, each with a twin under model
mismatch and estimate noise): every file runs its first pair, both ways, to a paired report."""

import pytest

from wallbounce.sim.scenario import DIAGRAMS_DIR
from wallbounce.sweep import LocalExecutor, load_sweep, read_rows, run_sweep, summarize

FAMILIES = ("obstacle_appearing", "shove_directions", "wall_braking", "corridor", "wall_angles")
FILES = [f"{family}{twin}" for family in FAMILIES for twin in ("", "_mismatch")]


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
