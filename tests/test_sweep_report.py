"""The sweep report (wallbounce.sweep.report) from a result table alone: survival per configuration,
the 90 % push and its ratio, failure reasons, throughput, and the plots."""

import json

import numpy as np
import pytest

from wallbounce import cli
from wallbounce.sweep import summarize, write_report
from wallbounce.sweep.report import logistic_fit


def synthetic_rows(n=400, seed=0):
    """Rows whose survival falls off logistically: 90 % at 60 N with arms, at 30 N without."""
    rng = np.random.default_rng(seed)
    rows = []
    for i in range(n):
        arms = i % 2 == 0
        magnitude = float(rng.uniform(0, 150))
        at_90, width = (60.0, 8.0) if arms else (30.0, 8.0)
        survive_probability = 1 / (1 + np.exp((magnitude - at_90) / width - np.log(9)))
        success = bool(rng.random() < survive_probability)
        failure = None if success else ("fell" if i % 3 else "hit_wall")
        rows.append({"trial": i, "params": {"push_magnitude": magnitude, "arm_contacts": arms},
                     "success": success, "failure": failure, "not_returned": not success,
                     "body_touched_wall": failure == "hit_wall", "max_lean_deg": 5.0 if success else 60.0,
                     "run": {"executor": "local:2", "session": "s1", "started_at": 100.0 + i,
                             "finished_at": 101.0 + i, "wall_time": 2.0 * (1 + i % 2),
                             "solve_time": {"hybrid_mpc": {"median": 0.004}}}})
    rows.append({"trial": n, "params": {"push_magnitude": 10.0, "arm_contacts": True}, "success": False,
                 "failure": "exception: RuntimeError: boom", "traceback": "Traceback ...",
                 "run": {"executor": "local:2", "session": "s1", "started_at": 100.0, "finished_at": 100.5,
                         "wall_time": 0.5}})
    return rows


def test_logistic_fit_recovers_known_coefficients():
    rng = np.random.default_rng(3)
    x = rng.uniform(0, 100, 5000)
    y = (rng.random(5000) < 1 / (1 + np.exp(-(4.0 - 0.08 * x)))).astype(float)
    a, b = logistic_fit(x, y)
    assert a == pytest.approx(4.0, rel=0.1) and b == pytest.approx(-0.08, rel=0.1)


def test_summary_finds_each_configurations_90_percent_push_and_the_ratio():
    summary = summarize(synthetic_rows())
    arms, ball = summary["configurations"]["arm_contacts"], summary["configurations"]["ball_drive_only"]
    assert arms["push_at_90_percent"]["logistic"] == pytest.approx(60.0, abs=8.0)
    assert ball["push_at_90_percent"]["logistic"] == pytest.approx(30.0, abs=8.0)
    assert summary["ratio_arm_contacts_to_ball_drive_only"] == pytest.approx(2.0, abs=0.6)
    low, high = arms["push_at_90_percent"]["first_bin_below"]
    assert 35.0 < high and low < 90.0
    # The exception is counted apart, not as a fall of the robot.
    assert arms["trials"] == 201 and arms["ran"] == 200 and arms["outcomes"]["exception"] == 1
    assert arms["survived"] + arms["outcomes"]["fell"] + arms["outcomes"]["hit_wall"] == 200
    assert sum(b["trials"] for b in arms["bins"]) == 200
    assert arms["median_solve_time_s"] == {"hybrid_mpc": 0.004}
    (session,) = summary["throughput"]
    assert session["trials"] == 401 and session["trials_per_minute"] == pytest.approx(60 * 401 / 400)


def test_all_surviving_or_all_failing_gives_no_threshold_but_says_why():
    rows = [r for r in synthetic_rows(60) if r["failure"] is None]
    summary = summarize(rows)
    for config in summary["configurations"].values():
        assert config["push_at_90_percent"]["logistic"] is None
        assert "100 %" in config["push_at_90_percent"]["note"]
    assert summary["ratio_arm_contacts_to_ball_drive_only"] is None


def test_report_files_come_from_the_table_alone(tmp_path, capsys):
    table = tmp_path / "sweep"
    table.mkdir()
    (table / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in synthetic_rows()))
    summary = write_report(table)
    assert json.loads((table / "summary.json").read_text()) == json.loads(json.dumps(summary))
    for name in ("survival.png", "failures.png"):
        assert (table / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    out = tmp_path / "elsewhere"
    assert cli.main(["sweep-report", str(table / "results.jsonl"), "--output", str(out)]) == 0
    assert "arm_contacts: " in capsys.readouterr().out and (out / "summary.json").exists()
    assert cli.main(["sweep-report", str(tmp_path / "nothing")]) == 2


def extrapolating_rows(n=300, seed=1):
    """Pushes up to 300 N only; survival falls through 90 % near 425 N: the fit must extrapolate."""
    rng = np.random.default_rng(seed)
    rows = []
    for i in range(n):
        magnitude = float(rng.uniform(0, 300))
        success = bool(rng.random() < 1 / (1 + np.exp((magnitude - 425.0) / 60.0 - np.log(9))))
        rows.append({"trial": i, "params": {"push_magnitude": magnitude}, "success": success,
                     "failure": None if success else "fell", "max_lean_deg": 1.0,
                     "run": {"started_at": 0.0, "finished_at": 1.0, "wall_time": 1.0}})
    return rows


def test_a_limit_outside_the_sampled_pushes_is_marked_with_its_interval(tmp_path, capsys):
    threshold = summarize(extrapolating_rows())["configurations"]["base"]["push_at_90_percent"]
    _, high = threshold["sampled_range"]
    assert threshold["logistic"] > high and threshold["extrapolated"]
    assert threshold["interval_95"][0] < threshold["logistic"] < threshold["interval_95"][1]
    assert "extrapolated" in threshold["note"] and f"{high:.1f} N sampled" in threshold["note"]
    (tmp_path / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in extrapolating_rows()))
    assert cli.main(["sweep-report", str(tmp_path)]) == 0
    assert "EXTRAPOLATED" in capsys.readouterr().out
    inside = summarize(synthetic_rows())["configurations"]["arm_contacts"]["push_at_90_percent"]
    assert not inside["extrapolated"] and inside["interval_95"][0] < 60.0 < inside["interval_95"][1]


def test_bin_intervals_are_scipys_binomial_intervals():
    from scipy.stats import binomtest

    for b in summarize(synthetic_rows())["configurations"]["ball_drive_only"]["bins"]:
        interval = binomtest(b["survived"], b["trials"]).proportion_ci(confidence_level=0.95)
        assert b["interval_95"] == [interval.low, interval.high]


def test_the_limits_ratio_is_left_out_when_a_limit_is_extrapolated(tmp_path, capsys):
    rows = synthetic_rows()
    inside = summarize(rows)
    assert inside["ratio_arm_contacts_to_ball_drive_only"] is not None
    # Without arms half the trials fail at any push and all past 120 N: survival is below 90 % from
    # the smallest push on, and the fit's 90 % point falls below the sampled pushes (a negative push).
    for r in rows:
        if not r["params"]["arm_contacts"]:
            survives = r["trial"] % 4 == 1 and r["params"]["push_magnitude"] < 120.0
            r["success"], r["failure"] = survives, None if survives else "fell"
    summary = summarize(rows)
    ball = summary["configurations"]["ball_drive_only"]["push_at_90_percent"]
    assert ball["extrapolated"] and ball["logistic"] < ball["sampled_range"][0]
    assert "below 90 % already at the smallest push sampled" in ball["note"]
    assert summary["ratio_arm_contacts_to_ball_drive_only"] is None
    (tmp_path / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    assert cli.main(["sweep-report", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "ball_drive_only: " in out and "ratio of the 90 % limits" not in out
    assert f"below 90 % from {ball['logistic']:.1f} N" not in out  # a negative push is no limit


@pytest.mark.parametrize("successes, n", [(0, 1), (0, 12), (12, 12), (3, 10), (7, 20), (50, 100)])
def test_clopper_pearson_is_the_exact_interval(successes, n):
    from scipy.stats import beta

    from wallbounce.sweep.report import clopper_pearson

    low, high = clopper_pearson(successes, n)
    # Its definition through the beta distribution's quantiles (scipy.stats.beta, not binomtest).
    expected_low = beta.ppf(0.025, successes, n - successes + 1) if successes else 0.0
    expected_high = beta.ppf(0.975, successes + 1, n - successes) if successes < n else 1.0
    assert (low, high) == pytest.approx((expected_low, expected_high), abs=1e-9)
    # At the edges by hand: P(0 of n) = (1 - high)^n = 2.5 %, and likewise for n of n.
    if successes == 0:
        assert high == pytest.approx(1 - 0.025 ** (1 / n))
    if successes == n:
        assert low == pytest.approx(0.025 ** (1 / n))


@pytest.mark.parametrize("only_arms, only_ball", [(0, 6), (6, 0), (1, 5), (2, 8), (9, 3), (4, 4), (0, 5), (0, 0)])
def test_the_exact_mcnemar_p_value_is_the_two_sided_binomial_tail(only_arms, only_ball):
    import math

    from wallbounce.sweep.report import mcnemar_exact

    # By hand: twice the smaller tail of Binomial(b + c, 1/2), at most 1.
    n, k = only_arms + only_ball, min(only_arms, only_ball)
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2**n if n else 0.5
    assert mcnemar_exact(only_arms, only_ball) == pytest.approx(min(1.0, 2 * tail))
    assert mcnemar_exact(0, 6) == pytest.approx(2 / 64)  # 0.03125: the smallest discordance significant at 95 %


def paired_rows(outcomes, exception_pairs=(), lone=()):
    """Rows of a paired sweep: pair k runs trial 2k with arms, 2k + 1 without, `outcomes[k]` = (arms, ball)."""
    rows = []
    for k, (arms, ball) in enumerate(outcomes):
        for arm_contacts, success in ((True, arms), (False, ball)):
            failure = None if success else "hit_wall"
            if k in exception_pairs and not arm_contacts:
                failure = "exception: RuntimeError: boom"
            rows.append({"trial": 2 * k + (not arm_contacts), "params": {"pair": k, "arm_contacts": arm_contacts},
                         "success": success and failure is None, "failure": failure, "max_lean_deg": 3.0,
                         "run": {"started_at": 0.0, "finished_at": 1.0, "wall_time": 1.0}})
    for k in lone:  # a pair with only its first run in the table (a sweep stopped half-way)
        rows.append({"trial": 2 * k, "params": {"pair": k, "arm_contacts": True}, "success": True, "failure": None,
                     "max_lean_deg": 3.0, "run": {"started_at": 0.0, "finished_at": 1.0, "wall_time": 1.0}})
    return rows


def test_the_paired_comparison_counts_discordant_pairs_and_tests_them():
    outcomes = [(True, True)] * 5 + [(True, False)] * 7 + [(False, True)] * 1 + [(False, False)] * 2
    rows = paired_rows(outcomes + [(True, True)], exception_pairs=(15,), lone=(16,))
    paired = summarize(rows)["paired"]
    assert (paired["pairs"], paired["complete_pairs"], paired["incomplete_pairs"]) == (17, 15, 2)
    assert (paired["both_survived"], paired["only_arm_contacts_survived"], paired["only_ball_drive_survived"],
            paired["neither_survived"]) == (5, 7, 1, 2)
    assert paired["pairs_only_arm_contacts_survived"] == list(range(5, 12)) and paired["pairs_only_ball_drive_survived"] == [12]
    assert paired["survival_arm_contacts"] == pytest.approx(12 / 15)
    assert paired["survival_ball_drive_only"] == pytest.approx(6 / 15)
    assert paired["survival_difference"] == pytest.approx(6 / 15)
    # By hand: 2 (1 + 8) / 2^8 = 0.0703: not significant at 95 %, although 7 of 8 discordant pairs favour arms.
    assert paired["mcnemar_exact_p"] == pytest.approx(18 / 256)
    assert not paired["significant"] and paired["better"] is None
    from wallbounce.sweep.report import clopper_pearson

    assert paired["interval_95_arm_contacts"] == clopper_pearson(12, 15)
    more = summarize(paired_rows([(True, False)] * 8 + [(True, True)] * 3))["paired"]
    assert more["mcnemar_exact_p"] == pytest.approx(2 / 256) and more["significant"]
    assert more["better"] == "arm_contacts"
    fewer = summarize(paired_rows([(False, True)] * 6))["paired"]
    assert fewer["significant"] and fewer["better"] == "ball_drive_only"
    assert "paired" not in summarize(synthetic_rows())  # an unpaired sweep has no paired section


def test_the_report_prints_the_paired_verdict(tmp_path, capsys):
    rows = paired_rows([(True, False)] * 8 + [(True, True)] * 3)
    (tmp_path / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    assert cli.main(["sweep-report", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "paired (11 complete pairs): both 3, only arm contacts 8, only ball drive 0" in out
    assert "p = 0.00781: arm contacts survives more often" in out
