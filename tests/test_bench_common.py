"""The benchmarks' shared statistics: asked to time nothing (`bench_ci_mpc.py --exact-states 0`, the
real-time path alone), they say "no samples" instead of failing."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))

from bench_common import NO_SAMPLES, exact_on_states, summarize  # noqa: E402


def test_summary_of_no_samples_says_so():
    summary = summarize([])
    assert summary["count"] == 0 and summary["note"] == NO_SAMPLES
    assert summary["median"] is None and summary["p99"] is None


def test_summary_of_samples():
    summary = summarize([3.0, 1.0, 2.0])
    assert (summary["median"], summary["min"], summary["max"], summary["count"]) == (2.0, 1.0, 3.0, 3)


def test_exact_solvers_on_no_states_solve_nothing(capsys):
    def make_problem(x0, plan):
        raise AssertionError("no problem is built for zero states")

    assert exact_on_states([("x0", "plan", "info")], make_problem, count=0, max_iterations=10) == {"note": NO_SAMPLES}
    assert NO_SAMPLES in capsys.readouterr().out


def test_plan_age_summary_counts_the_start_up_apart():
    from bench_common import plan_age_summary

    from wallbounce.hardware.messages import status_message

    def status(utime_ms, last_state_utime, degraded, plan_age=-1.0):
        return status_message(utime=1000 * utime_ms, last_state_utime=last_state_utime, mode=2, watchdog_active=False,
                              states_accepted=0, commands_published=0, watchdog_trips=0, rejects={},
                              plan_age_ms=plan_age, plan_degraded=degraded)

    statuses = [status(0, 0, True),  # before the first state: not the session's
                status(20, 5000, True), status(40, 10000, True), status(60, 15000, False, 10.0),
                status(80, 20000, True, 60.0), status(100, 25000, False, 5.0), status(120, 30000, False, 5.0)]
    summary = plan_age_summary(statuses)
    assert summary["status_samples"] == 6 and summary["degraded_samples_share"] == 3 / 6
    assert summary["startup_ms"] == 40.0 and summary["degraded_after_startup_share"] == 1 / 4
    assert summary["plan_age_ms"]["hybrid"]["count"] == 4
    never = plan_age_summary(statuses[:3])
    assert never["startup_ms"] is None and never["degraded_after_startup_share"] is None
