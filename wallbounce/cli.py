"""The `wallbounce` command line: `wallbounce run [SCENARIO.yaml] [--output DIR]`."""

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


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="wallbounce", description=__doc__)
    commands = parser.add_subparsers(dest="command", required=True)
    run = commands.add_parser("run", help="simulate a scenario, show it in Meshcat and record it")
    run.add_argument("scenario", nargs="?", default=str(DEFAULT_SCENARIO),
                     help="scenario YAML (default: diagrams/disturbance_rejection.yaml, shoved towards a wall)")
    run.add_argument("--output", "-o", type=Path, help="output directory (default: a new folder under runs/)")
    run.add_argument("--no-meshcat", action="store_true", help="simulate without Meshcat or recording")
    run.set_defaults(func=_run)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
