"""The `wallbounce` command line: `wallbounce run [SCENARIO.yaml] [--output DIR]`;
`wallbounce sweep SWEEP.yaml --output DIR` (Monte Carlo trials, resumable, then the report);
`wallbounce sweep-report DIR` (plots and summary.json from a result table)."""

import argparse
import datetime
import logging
import sys
from pathlib import Path

from wallbounce.scenario import DEFAULT_SCENARIO, ScenarioError, load_scenario


def _run(args) -> int:
    from wallbounce.simulation import (
        run_scenario,  # imports pydrake's simulator only when needed
    )

    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    if args.no_meshcat:
        scenario.visualization.meshcat = False
    output = args.output or Path("runs") / (
        f"{datetime.datetime.now():%Y%m%d-%H%M%S}-{scenario.name}")
    print(f"Running scenario '{scenario.name}' ({scenario.duration} s) from {args.scenario}")
    summary = run_scenario(scenario, Path(output))
    print(f"Done in {summary.wall_time:.1f} s ({summary.realtime_factor:.2f}x real time); "
          f"max lean {summary.max_lean_deg:.1f} deg, max contact force {summary.max_contact_force:.1f} N"
          f"{', FELL' if summary.fell else ''}")
    print(f"Wrote {output}/summary.json, diagram.dot" + (f", {Path(summary.html).name}" if summary.html else ""))
    return 1 if summary.fell else 0


def _sweep(args) -> int:
    from wallbounce.sweep import SweepError, load_sweep, make_executor, run_sweep, write_report
    from wallbounce.sweep.executors import SweepTimeout

    try:
        sweep = load_sweep(args.sweep)
        executor = make_executor(args.executor, args.workers, args.scheduler)
    except (ScenarioError, ValueError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    logging.getLogger("distributed").setLevel(logging.WARNING)  # a LocalCluster's start-up chatter
    output = args.output or Path("runs") / "sweeps" / sweep.spec.name
    trials = args.trials if args.trials is not None else sweep.spec.trials
    if trials < 1:
        print(f"error: --trials: needs at least 1, got {trials}", file=sys.stderr)
        return 2
    print(f"Sweep '{sweep.spec.name}': {trials} trials of {sweep.source} on {executor.name} into {output}")
    try:
        outcome = run_sweep(sweep, output, executor, trials=trials)
    except (SweepError, SweepTimeout) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(f"Ran {len(outcome.ran)} trials in {outcome.elapsed:.1f} s ({outcome.trials_per_minute:.2f} trials/min), "
          f"{len(outcome.skipped)} already in the table")
    if not args.no_report:
        _print_report(write_report(output), output)
    return 0


def _sweep_report(args) -> int:
    from wallbounce.sweep import SweepError, write_report

    try:
        summary = write_report(args.table, args.output)
    except SweepError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    _print_report(summary, args.output or args.table)
    return 0


def _print_report(summary: dict, output) -> None:
    for label, config in summary["configurations"].items():
        threshold = config.get("push_at_90_percent", {})
        at = threshold.get("logistic")
        where = f"below 90 % from {at:.1f} N" if at is not None else threshold.get("note", "")
        print(f"  {label}: {config['survived']}/{config['ran']} survived" + (f"; {where}" if where else ""))
    ratio = summary.get("ratio_arm_contacts_to_ball_drive_only")
    if ratio:
        print(f"  ratio (arm contacts / ball drive only): {ratio:.2f}")
    print(f"Wrote {output}/summary.json, survival.png, failures.png")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="wallbounce", description=__doc__)
    commands = parser.add_subparsers(dest="command", required=True)
    run = commands.add_parser("run", help="simulate a scenario, show it in Meshcat and record it")
    run.add_argument("scenario", nargs="?", default=str(DEFAULT_SCENARIO),
                     help="scenario YAML (default: diagrams/disturbance_rejection.yaml, shoved towards a wall)")
    run.add_argument("--output", "-o", type=Path, help="output directory (default: a new folder under runs/)")
    run.add_argument("--no-meshcat", action="store_true", help="simulate without Meshcat or recording")
    run.set_defaults(func=_run)
    sweep = commands.add_parser("sweep", help="run a sweep file's trials (resumes an interrupted sweep), then report")
    sweep.add_argument("sweep", help="sweep YAML (e.g. diagrams/sweeps/push_survival.yaml)")
    sweep.add_argument("--output", "-o", type=Path, help="result directory (default: runs/sweeps/NAME)")
    sweep.add_argument("--executor", choices=("local", "dask"), default="local",
                       help="local: a process pool here (default); dask: Dask distributed")
    sweep.add_argument("--workers", type=int, help="worker processes (local, or a LocalCluster; default: CPUs)")
    sweep.add_argument("--scheduler", help="with --executor dask: a running cluster's scheduler address")
    sweep.add_argument("--trials", type=int, help="run the first N trials only (more later: rerun with more)")
    sweep.add_argument("--no-report", action="store_true", help="skip the plots and summary.json")
    sweep.set_defaults(func=_sweep)
    report = commands.add_parser("sweep-report", help="plots and summary.json from a sweep's result table")
    report.add_argument("table", type=Path, help="a sweep's output directory (or its results.jsonl)")
    report.add_argument("--output", "-o", type=Path, help="where to write (default: beside the table)")
    report.set_defaults(func=_sweep_report)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
