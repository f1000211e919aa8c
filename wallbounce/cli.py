"""The `wallbounce` command line (also `python -m wallbounce`): `wallbounce run [SCENARIO.yaml] [--output DIR]`
(exit status 1 when the robot fell or a contact was impossible, 2 for a refused input);
`wallbounce plot RUN_DIR` (a run's signals drawn into RUN_DIR/signals.png);
`wallbounce sweep SWEEP.yaml --output DIR` (Monte Carlo trials, resumable, then the report);
`wallbounce sweep-report DIR` (plots and summary.json from a result table); on the LCM bus,
`wallbounce hardware [wallbounce/diagrams/hardware.yaml]` (the controller) and `wallbounce robot-sim SCENARIO.yaml`
(a simulated robot)."""

import argparse
import datetime
import logging
import sys
from pathlib import Path

from wallbounce.sim.scenario import DEFAULT_SCENARIO, ScenarioError, load_scenario


def _run(args) -> int:
    from wallbounce.sim.simulation import run_scenario

    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    if args.no_meshcat:
        scenario.visualization.meshcat = False
    if args.real_time:
        scenario.latency.real_time = True
    output = args.output or Path("runs") / (
        f"{datetime.datetime.now():%Y%m%d-%H%M%S}-{scenario.name}")
    print(f"Running scenario '{scenario.name}' ({scenario.duration} s) from {args.scenario}"
          + (" in real time, the MPCs on the wall clock" if scenario.latency.real_time else ""))
    summary = run_scenario(scenario, Path(output))
    print(f"Done in {summary.wall_time:.1f} s ({summary.realtime_factor:.2f}x real time); "
          f"max lean {summary.max_lean_deg:.1f} deg, max contact force {summary.max_contact_force:.1f} N"
          f"{', FELL' if summary.fell else ''}")
    impossible = summary.impossible_contact
    if impossible:
        print(f"FAILED: impossible contact at t = {impossible['time']:.3f} s between "
              f"{' and '.join(impossible['pair'])}: {impossible['bound']} ({impossible['force']:.0f} N, "
              f"{1e3 * impossible['penetration']:.1f} mm deep)")
    for name, c in summary.mpc.items():
        print(f"  {name}: {c['ticks']} ticks, {c['failures']} failed, {c['rejected']} rejected, "
              f"{c['relaxed']} relaxed (by up to {c['max_relaxation']:.3g}), mean solve {1e3 * c['mean_solve_time']:.1f} ms")
    print(f"Wrote {output}/summary.json, signals.npz, diagram.dot"
          + (f", {Path(summary.html).name}" if summary.html else ""))
    return 1 if summary.failed else 0


def _plot(args) -> int:
    from wallbounce.sim.plot import PlotError, plot_run

    try:
        print(f"Wrote {plot_run(args.run_dir, args.output)}")
    except PlotError as error:  # matplotlib missing, or no signals.npz in the directory
        print(f"error: {error}", file=sys.stderr)
        return 2
    return 0


def _sweep(args) -> int:
    from wallbounce.sweep import SweepError, load_sweep, make_executor, read_rows, run_sweep, write_report
    from wallbounce.sweep.executors import SweepTimeout
    from wallbounce.sweep.report import is_exception
    from wallbounce.sweep.spec import MAX_TRIALS

    try:
        sweep = load_sweep(args.sweep)
        executor = make_executor(args.executor, args.workers, args.scheduler)
    except (ScenarioError, ValueError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    logging.getLogger("distributed").setLevel(logging.WARNING)  # a LocalCluster's start-up chatter
    output = args.output or Path("runs") / "sweeps" / sweep.spec.name
    trials = args.trials if args.trials is not None else sweep.spec.trials
    if not 1 <= trials <= MAX_TRIALS:
        print(f"error: --trials: must be in [1, {MAX_TRIALS}], got {trials}", file=sys.stderr)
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
    rows = read_rows(output, skipped=[])
    if not any(not is_exception(row) for row in rows):
        print(f"error: no trial completed ({len(rows)} raised an exception; their tracebacks are in "
              f"{output}/results.jsonl)", file=sys.stderr)
        return 1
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
    for problem in summary.get("skipped_rows", []):
        print(f"warning: {problem}", file=sys.stderr)
    for label, config in summary["configurations"].items():
        threshold = config.get("push_at_90_percent", {})
        at = threshold.get("logistic")
        where = threshold.get("note", "")
        if at is not None and at >= threshold["sampled_range"][0]:  # below the range the note says all
            low, high = threshold["interval_95"]
            where = f"below 90 % from {at:.1f} N (95 % interval {low:.1f} to {high:.1f} N)" + (
                f"; {where.upper()}" if threshold.get("extrapolated") else "")
        interval = config.get("interval_95")
        within = f" (95 % {interval[0]:.2f} to {interval[1]:.2f})" if interval else ""
        print(f"  {label}: {config['survived']}/{config['ran']} survived{within}" + (f"; {where}" if where else ""))
    ratio = summary.get("ratio_arm_contacts_to_ball_drive_only")
    if ratio:
        print(f"  ratio of the 90 % limits (arm contacts / ball drive only): {ratio:.2f}")
    paired = summary.get("paired")
    if paired:
        verdict = (f"{paired['better'].replace('_', ' ')} survives more often" if paired["significant"]
                   else "no significant difference")
        print(f"  paired ({paired['complete_pairs']} complete pairs): both {paired['both_survived']}, only arm contacts "
              f"{paired['only_arm_contacts_survived']}, only ball drive {paired['only_ball_drive_survived']}, neither "
              f"{paired['neither_survived']}; exact McNemar p = {paired['mcnemar_exact_p']:.3g}: {verdict} (95 %)")
    print(f"Wrote {output}/summary.json, survival.png, failures.png")
def _hardware(args) -> int:
    import dataclasses

    from wallbounce.hardware.config import load_hardware_config
    from wallbounce.hardware.loop import MessageDrivenLoop, StopFlag

    try:
        config, scenario = load_hardware_config(args.config)
        if args.scenario:
            scenario = load_scenario(args.scenario)
    except ScenarioError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    if args.lcm_url:
        config.lcm = dataclasses.replace(config.lcm, url=args.lcm_url)
    if args.state_timeout is not None:
        config.state_timeout = args.state_timeout
    if args.fixed_latency:
        config.real_time = False
    stop = StopFlag()
    stop.install()
    loop = MessageDrivenLoop(config, scenario)
    print(f"hardware: controller '{scenario.controller}' of {scenario.name} on {config.lcm.url} "
          f"(state {config.lcm.state_channel}, command {config.lcm.command_channel})", flush=True)
    counters = loop.run(stop, duration=args.duration)
    print(f"hardware: stopped ({stop.signal_name or 'duration'}): {counters}; rejected "
          f"{ {r: n for r, n in loop.filter.rejects.counts.items() if n} }", flush=True)
    return 0


def _robot_sim(args) -> int:
    import dataclasses
    import json

    from wallbounce.hardware.loop import StopFlag
    from wallbounce.hardware.messages import LcmBus
    from wallbounce.hardware.robot_sim import RobotProcess, RobotSimOptions, RobotSimulation

    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    for key in ("rate", "command_timeout", "lockstep_timeout"):
        if not getattr(args, key) > 0:
            print(f"error: --{key.replace('_', '-')} must be positive", file=sys.stderr)
            return 2
    options = RobotSimOptions(rate=args.rate, command_timeout=args.command_timeout, lockstep=args.lockstep,
                              lockstep_timeout=args.lockstep_timeout, duration=args.duration,
                              bus=LcmBus(url=args.lcm_url) if args.lcm_url else LcmBus())
    stop = StopFlag()
    stop.install()
    process = RobotProcess(RobotSimulation(scenario), options)
    print(f"robot-sim: {scenario.name} at {options.rate:g} Hz ({'lockstep' if options.lockstep else 'real time'}) "
          f"on {options.bus.url}", flush=True)
    run = process.run(stop)
    summary = json.dumps(dataclasses.asdict(run), indent=2)
    if args.summary:
        Path(args.summary).write_text(summary)
    print(f"robot-sim: done at t = {run.duration:.3f} s ({run.stopped_by or 'duration'}); "
          f"{run.commands_applied} of {run.states_published} steps on remote commands, final pose {run.final_pose}",
          flush=True)
    return 1 if run.fell else 0


def main(argv=None) -> int:
    import wallbounce

    parser = argparse.ArgumentParser(prog="wallbounce", description=__doc__)
    parser.add_argument("--version", action="version", version=f"wallbounce {wallbounce.__version__}")
    commands = parser.add_subparsers(dest="command", required=True)
    run = commands.add_parser("run", help="simulate a scenario, show it in Meshcat and record it")
    run.add_argument("scenario", nargs="?", default=str(DEFAULT_SCENARIO),
                     help="scenario YAML (default: the shipped disturbance_rejection.yaml, shoved towards a wall)")
    run.add_argument("--output", "-o", type=Path, help="output directory (default: a new folder under runs/)")
    run.add_argument("--no-meshcat", action="store_true", help="simulate without Meshcat or recording")
    run.add_argument("--real-time", action="store_true",
                     help="pace the simulation at wall-clock rate, each MPC solving asynchronously in a process "
                          "of its own (what real solve times do; not reproducible)")
    run.set_defaults(func=_run)
    plot = commands.add_parser("plot", help="draw a run's signals (position, lean, hand forces, contact modes)")
    plot.add_argument("run_dir", type=Path, help="a `wallbounce run` output directory (holds signals.npz)")
    plot.add_argument("--output", "-o", type=Path, help="image to write (default: RUN_DIR/signals.png)")
    plot.set_defaults(func=_plot)
    sweep = commands.add_parser("sweep", help="run a sweep file's trials (resumes an interrupted sweep), then report")
    sweep.add_argument("sweep", help="sweep YAML (e.g. wallbounce/diagrams/sweeps/push_survival.yaml)")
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
    hardware = commands.add_parser("hardware", help="the controller on the LCM bus, clocked by the robot's state")
    hardware.add_argument("config", nargs="?", default=str(DEFAULT_SCENARIO.parent / "hardware.yaml"),
                          help="hardware configuration (default: wallbounce/diagrams/hardware.yaml)")
    hardware.add_argument("--scenario", help="use this scenario's controller instead of the configuration's")
    hardware.add_argument("--lcm-url", help="LCM URL (default: the configuration's, loopback multicast)")
    hardware.add_argument("--state-timeout", type=float, help="watchdog timeout, s (default: the configuration's)")
    hardware.add_argument("--duration", type=float, help="stop after this many seconds (default: on Ctrl-C/SIGTERM)")
    hardware.add_argument("--fixed-latency", action="store_true",
                          help="the scenario's fixed plan latencies instead of the MPCs on the wall clock (for a "
                               "robot in --lockstep: each state may wait for its plans)")
    hardware.set_defaults(func=_hardware)
    robot = commands.add_parser("robot-sim", help="a simulated robot on the LCM bus: publishes state, applies commands")
    robot.add_argument("scenario", help="scenario YAML (the plant, walls, pushes, initial state, duration)")
    robot.add_argument("--lcm-url", help="LCM URL (default: loopback multicast, ttl=0)")
    robot.add_argument("--rate", type=float, default=200.0, help="state messages per second (default 200)")
    robot.add_argument("--command-timeout", type=float, default=0.02,
                       help="a command answering an older state is stale: onboard control (s, default 0.02)")
    robot.add_argument("--lockstep", action="store_true",
                       help="wait for the command answering each state before stepping (deterministic)")
    robot.add_argument("--lockstep-timeout", type=float, default=30.0, help="longest wait for it, s (default 30)")
    robot.add_argument("--duration", type=float, help="simulated seconds (default: the scenario's)")
    robot.add_argument("--summary", type=Path, help="write the run's summary JSON here")
    robot.set_defaults(func=_robot_sim)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
