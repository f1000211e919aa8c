"""Sweep files (wallbounce.sweep.spec): shipped files load, malformed ones fail naming the key before
any trial runs, and sampling is seeded per trial and per parameter."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from pydrake.common.yaml import yaml_dump_typed
from sweep_helpers import BASE, SHORT_SWEEP, write_sweep

from wallbounce import cli
from wallbounce.sim.scenario import DIAGRAMS_DIR, Scenario, ScenarioError
from wallbounce.sweep import SweepError, load_sweep, parse_sweep, trial_tasks
from wallbounce.sweep.trial import trial_scenario

SHIPPED = sorted((DIAGRAMS_DIR / "sweeps").glob("*.yaml"))
MEASURED_LATENCY = Path(__file__).parent / "data" / "measured_latency.yaml"


def test_there_are_shipped_sweeps():
    assert any(p.name == "push_survival.yaml" for p in SHIPPED)


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_shipped_sweep_loads_and_samples(path):
    sweep = load_sweep(path)
    scenario = sweep.base_scenario()
    assert not scenario.visualization.meshcat
    for task in trial_tasks(sweep, range(20)):
        trial_scenario(task)  # a valid scenario: no robot starting against a wall, in a box, ...


FAMILIES = ("obstacle_appearing", "shove_directions", "wall_braking", "corridor", "wall_angles")


@pytest.mark.parametrize("family", FAMILIES)
def test_each_family_is_paired_and_has_a_twin_under_mismatch_and_noise(family):
    nominal, mismatch = (load_sweep(DIAGRAMS_DIR / "sweeps" / f"{name}.yaml") for name in (family, f"{family}_mismatch"))
    assert nominal.spec.paired and mismatch.spec.paired and nominal.base_yaml == mismatch.base_yaml
    assert nominal.base_scenario().controller == "bilevel"
    for trial in range(4):
        drawn, twin = nominal.parameters(trial), mismatch.parameters(trial)
        assert {k: twin[k] for k in drawn} == drawn  # the same seed: the family's draws, plus the errors
        assert {"body_mass_offset", "body_com_offset_x", "estimate_position_noise"} <= twin.keys() - drawn.keys()


PAIRED = SHORT_SWEEP.replace("  arm_contacts: [true, false]\n", "").replace(
    "overrides: {controller: balance, duration: 1.0}", "overrides: {controller: bilevel, duration: 1.0, latency: 0.02}"
) + "paired: true\n"


def test_a_paired_sweep_runs_each_draw_with_and_without_arm_contacts():
    sweep = parse_sweep(PAIRED, "paired.yaml")
    params = [sweep.parameters(i) for i in range(8)]
    for k in range(4):
        arms, ball = params[2 * k], params[2 * k + 1]
        assert (arms.pop("arm_contacts"), ball.pop("arm_contacts")) == (True, False)
        assert arms == ball and arms["pair"] == k  # every draw, the noise seed too
        assert "estimate_noise_seed" in arms
    assert len({p["push_magnitude"] for p in params}) == 4
    # Draw k of a paired sweep is trial k of the same sweep unpaired: the draws are the trials'.
    unpaired = parse_sweep(PAIRED.replace("paired: true", "paired: false"), "unpaired.yaml")
    for k in range(4):
        assert {key: v for key, v in params[2 * k].items() if key != "pair"} == unpaired.parameters(k)
    # Both runs of a pair get the same scenario but for the arm contacts.
    first, second = (trial_scenario(task) for task in trial_tasks(sweep, [4, 5]))
    assert (first.arm_contacts, second.arm_contacts) == (True, False)
    second.arm_contacts = True
    assert yaml_dump_typed(first, schema=Scenario) == yaml_dump_typed(second, schema=Scenario)


@pytest.mark.parametrize("change, key, reason", [
    (lambda t: t.replace("vary:\n", "vary:\n  arm_contacts: [true, false]\n"), "vary.arm_contacts", "leave it out"),
    (lambda t: t.replace("trials: 4", "trials: 5"), "trials", "even"),
    (lambda t: t.replace("controller: bilevel", "controller: balance"), "paired", "balance controller"),
])
def test_a_paired_sweep_refuses_what_would_break_its_pairs(tmp_path, change, key, reason):
    with pytest.raises(SweepError) as info:
        load_sweep(write_sweep(tmp_path, change(PAIRED)))
    assert info.value.key == key and reason in info.value.reason, str(info.value)


def test_push_survival_is_the_issue_campaign():
    sweep = load_sweep(DIAGRAMS_DIR / "sweeps" / "push_survival.yaml")
    assert sweep.spec.trials >= 200
    assert sweep.base_scenario().controller == "bilevel"
    params = [sweep.parameters(i) for i in range(sweep.spec.trials)]
    assert sum(p["arm_contacts"] for p in params) == sweep.spec.trials // 2
    magnitudes = [p["push_magnitude"] for p in params]
    assert min(magnitudes) < 10 and max(magnitudes) > 250  # past where both configurations survive (120 N)


def sweep_text(vary="", extra="", overrides="{controller: balance}", scenario=str(BASE)):
    return f"scenario: {scenario}\noverrides: {overrides}\n{extra}" + (f"vary:\n{vary}" if vary else "")


# (id, file text, expected key, a piece of the reason)
FAILURES = [
    ("unknown_top_level", sweep_text(extra="trails: 10\n"), "trails", "unknown key"),
    ("unknown_parameter", sweep_text("  push_force: {value: 3}\n"), "vary.push_force", "unknown key"),
    ("unknown_distribution", sweep_text("  push_magnitude: {gaussian: [1, 2]}\n"), "vary.push_magnitude.gaussian",
     "unknown key"),
    ("string_for_number", sweep_text("  push_magnitude: {uniform: [0, lots]}\n"), "vary.push_magnitude.uniform[1]",
     "expected float"),
    ("number_for_bools", sweep_text("  arm_contacts: [1, 0]\n"), "vary.arm_contacts[0]", "expected bool"),
    ("two_kinds", sweep_text("  push_magnitude: {value: 3, uniform: [0, 5]}\n"), "vary.push_magnitude",
     "exactly one"),
    ("no_kind", sweep_text("  push_magnitude: {}\n"), "vary.push_magnitude", "exactly one"),
    ("uniform_reversed", sweep_text("  push_magnitude: {uniform: [50, 10]}\n"), "vary.push_magnitude.uniform",
     "low <= high"),
    ("uniform_one_number", sweep_text("  push_magnitude: {uniform: [50]}\n"), "vary.push_magnitude.uniform",
     "needs 2"),
    ("negative_push", sweep_text("  push_magnitude: {uniform: [-5, 10]}\n"), "vary.push_magnitude.uniform",
     "not be negative"),
    ("normal_too_wide", sweep_text("  contact_mu: {normal: [0.6, 0.2]}\n"), "vary.contact_mu.normal", "6 std"),
    ("normal_zero_std", sweep_text("  body_com_offset_x: {normal: [0.0, 0.0]}\n"), "vary.body_com_offset_x.normal",
     "positive std"),
    ("choice_out_of_range", sweep_text("  contact_f_max: {choice: [10, 0]}\n"), "vary.contact_f_max.choice",
     "positive"),
    ("nan_value", sweep_text("  push_duration: {value: .nan}\n"), "vary.push_duration.value", "finite"),
    ("zero_trials", sweep_text(extra="trials: 0\n"), "trials", "in [1, 100000]"),
    ("negative_seed", sweep_text(extra="seed: -1\n"), "seed", "non-negative"),
    ("zero_timeout", sweep_text(extra="trial_timeout: 0\n"), "trial_timeout", "positive"),
    ("bad_controller", sweep_text(overrides="{controller: lqr}"), "overrides.controller", "balance"),
    ("negative_latency", sweep_text(overrides="{latency: -1.0}"), "overrides.latency", "fixed delay"),
    ("measured_latency", sweep_text(overrides="{controller: bilevel}", scenario=str(MEASURED_LATENCY)),
     "overrides.latency", "measured"),
    ("negative_criterion", sweep_text(extra="success: {return_radius: -0.1}\n"), "success.return_radius",
     "not be negative"),
    ("no_scenario", "trials: 3\n", "scenario", "the base scenario file"),
    ("missing_scenario", sweep_text(scenario="no_such.yaml"), "scenario", "no scenario file"),
]


@pytest.mark.parametrize("case, text, key, reason", FAILURES, ids=[f[0] for f in FAILURES])
def test_malformed_sweep_names_file_and_key(tmp_path, case, text, key, reason):
    path = write_sweep(tmp_path, text, f"bad_{case}.yaml")
    with pytest.raises(SweepError) as info:
        load_sweep(path)
    err = info.value
    assert err.key == key, str(err)
    assert reason.lower() in err.reason.lower(), str(err)
    assert str(err).startswith(f"{path}: {key}: ")


def test_parameters_the_base_scenario_lacks_are_refused(tmp_path):
    base = write_sweep(tmp_path, "duration: 1.0\n", "no_push_no_wall.yaml")
    for parameter in ("push_start", "wall_angle_deg"):
        with pytest.raises(SweepError) as info:
            parse_sweep(sweep_text(f"  {parameter}: {{value: 0.5}}\n", scenario=str(base)), "s.yaml")
        assert info.value.key == f"vary.{parameter}"


def test_a_bad_base_scenario_is_named_by_its_own_file(tmp_path):
    base = write_sweep(tmp_path, "duration: -1.0\n", "bad_base.yaml")
    with pytest.raises(ScenarioError) as info:
        parse_sweep(sweep_text(scenario=str(base)), "s.yaml")
    assert info.value.source == str(base) and info.value.key == "duration"


def test_the_command_line_refuses_a_malformed_sweep_before_running_anything(tmp_path, capsys):
    path = write_sweep(tmp_path, sweep_text("  push_magnitude: {uniform: [50, 10]}\n"))
    output = tmp_path / "out"
    assert cli.main(["sweep", str(path), "--output", str(output)]) == 2
    assert f"{path}: vary.push_magnitude.uniform: " in capsys.readouterr().err
    assert not output.exists()


def test_sampling_is_seeded_per_trial_and_per_parameter(tmp_path):
    sweep = parse_sweep(SHORT_SWEEP, "s.yaml")
    first = [sweep.parameters(i) for i in range(4)]
    assert first == [sweep.parameters(i) for i in range(4)]
    assert first[2] == sweep.parameters(2)  # any order, any process: a function of (seed, trial)
    assert len({p["push_magnitude"] for p in first}) == 4
    assert [p["arm_contacts"] for p in first] == [True, False, True, False]
    # Another parameter varying does not move this one's draws.
    fewer = parse_sweep(SHORT_SWEEP.replace("  body_mass_offset: {normal: [0.0, 0.03]}\n", ""), "s.yaml")
    assert [fewer.parameters(i)["push_magnitude"] for i in range(4)] == [p["push_magnitude"] for p in first]
    reseeded = parse_sweep(SHORT_SWEEP.replace("seed: 11", "seed: 12"), "s.yaml")
    assert reseeded.parameters(0)["push_magnitude"] != first[0]["push_magnitude"]
    assert all(20.0 <= p["push_magnitude"] <= 200.0 and 0.1 <= p["push_start"] <= 0.3 for p in first)


def test_distributions_sample_what_they_say():
    sweep = parse_sweep(sweep_text("  push_magnitude: {normal: [80, 5]}\n  contact_mu: {choice: [0.3, 0.9]}\n"
                                   "  contact_f_max: {cycle: [10, 20, 30]}\n  push_duration: {value: 0.25}\n"),
                        "s.yaml")
    params = [sweep.parameters(i) for i in range(600)]
    magnitudes = np.array([p["push_magnitude"] for p in params])
    assert abs(magnitudes.mean() - 80) < 1.0 and abs(magnitudes.std() - 5) < 0.6
    assert {p["contact_mu"] for p in params} == {0.3, 0.9}
    assert [p["contact_f_max"] for p in params[:4]] == [10, 20, 30, 10]
    assert {p["push_duration"] for p in params} == {0.25}


def test_fingerprint_ignores_the_trial_count_only():
    sweep = parse_sweep(SHORT_SWEEP, "s.yaml")
    assert parse_sweep(SHORT_SWEEP.replace("trials: 4", "trials: 40"), "s.yaml").fingerprint() == sweep.fingerprint()
    assert parse_sweep(SHORT_SWEEP.replace("seed: 11", "seed: 1"), "s.yaml").fingerprint() != sweep.fingerprint()
    changed = dataclasses.replace(sweep, base_yaml=sweep.base_yaml.replace("duration: 1.0", "duration: 2.0"))
    assert changed.fingerprint() != sweep.fingerprint()
