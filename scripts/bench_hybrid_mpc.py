"""Hybrid MPC timing: the real-time path per tick in closed loop with contact switches, and the exact path.

A closed-loop run with the SRB model as the plant (the walls deliver the planned hand forces): the
robot heads for a wall 0.7 m ahead at 1 m/s, asked to hold 0.2 m from its start, on the schedule
"left arm closed from 0.35 s to 0.9 s" (a touch-down and a lift-off). For N = 10, 20 and 50 it records
per tick the wall time, SQP and QP iterations, success and the plan's worst contact-row violation, over
at least 200 ticks at 200 Hz. On a few recorded states it then solves the same problem with SNOPT and
Ipopt (warm-started from the real-time plan). Prints medians, writes docs/benchmarks/bench_hybrid_mpc.json.
With --scenario FILE the environment is that scenario's walls and surfaces instead; the loop, its start
and its schedule stay (with pillar_turn.yaml the closed left hand reaches for the pillar ahead-left of its
path; that scenario's world is an SDFormat file).
Usage: python3 scripts/bench_hybrid_mpc.py [--ticks 200] [--exact-states 3] [--solver piqp|clarabel|osqp]
       [--scenario FILE] [--output FILE]
"""

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_common import exact_on_states, tick_line, tick_statistics, wall_ahead_world, write_results  # noqa: E402

from wallbounce.contact import hybrid  # noqa: E402
from wallbounce.model import layout, srb
from wallbounce.mpc.hybrid_mpc import HybridMpc, HybridProblem  # noqa: E402
from wallbounce.mpc.reference import hold_position  # noqa: E402
from wallbounce.mpc.schedule import ContactSchedule  # noqa: E402
from wallbounce.mpc.tracking import MpcParams, hybrid_mpc_params, reference_states  # noqa: E402
from wallbounce.sim.model_plant import model_in_the_loop, srb_model_plant  # noqa: E402

REFERENCE = hold_position([0.2, 0.0])
SCHEDULE = ContactSchedule((((0.35, 0.9),), ()))


def closed_loop(model, environment, contact, params, ticks, on_tick=None):
    """`ticks` closed-loop ticks of the hybrid MPC on its model: a (x0, plan, info, violations) record a
    tick. `on_tick(records)`, if given, runs after each tick (a peer timed tick by tick beside ours)."""
    x0 = srb.upright_states(model, [0.0, 0.0], [1.0, 0.0])[0]
    mpc = HybridMpc(model, environment, contact, params)
    simulator, context = model_in_the_loop(mpc, srb_model_plant(model, x0), REFERENCE, SCHEDULE)
    simulator.Initialize()
    records = []
    for k in range(1, ticks + 1):
        simulator.AdvanceTo((k + 0.5) / params.rate)
        memory = mpc.memory(context)
        violation = mpc.problem.violations(memory.plan.states, memory.plan.inputs[:-1])
        records.append((memory.last_x0.copy(), memory.plan, memory.last_info, violation))
        if on_tick is not None:
            on_tick(records)
    return records


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--ticks", type=int, default=200)
    parser.add_argument("--exact-states", type=int, default=3)
    parser.add_argument("--solver", default=hybrid_mpc_params().solver, choices=["piqp", "active_set", "clarabel", "osqp"],
                        help="the real-time path's QP solver (default: the hybrid MPC's own)")
    parser.add_argument("--scenario", type=Path, help="take the environment from this scenario file")
    parser.add_argument("--output", type=Path)
    args = parser.parse_args()
    model, environment, contact = wall_ahead_world()
    if args.scenario is not None:
        from wallbounce.sim.builder import scene_of
        from wallbounce.sim.scenario import load_scenario

        environment = scene_of(load_scenario(args.scenario)).environment
    results = {}
    for n in (10, 20, 50):
        params = MpcParams(num_intervals=n, rate=200.0, solver=args.solver)
        records = closed_loop(model, environment, contact, params, args.ticks)
        violations = np.array([r[3].max(axis=(0, 1)) for r in records])
        row = {**tick_statistics([r[2] for r in records]),
               "max_gap_violation_m": float(violations[:, hybrid.GAP].max()),
               "max_velocity_violation_m_s": float(violations[:, hybrid.VELOCITY].max())}
        print(f"{tick_line(n, row)}; worst gap {1e3 * row['max_gap_violation_m']:.2f} mm, "
              f"velocity {1e2 * row['max_velocity_violation_m_s']:.2f} cm/s", flush=True)
        if n == 20:
            def make_problem(x0, plan):
                problem = HybridProblem(model, environment, contact, params)
                problem.set_reference(reference_states(REFERENCE, plan.times, x0[layout.YAW]))
                problem.set_schedule(SCHEDULE, plan.times)
                return problem

            row["exact"] = exact_on_states(records, make_problem, args.exact_states, max_iterations=200)
        results[f"N{n}"] = row
    path = write_results("bench_hybrid_mpc", {"budget_ms": 5.0, "paper_ms": 1.98, "qp_solver": args.solver,
                                              "scenario": str(args.scenario or "wall ahead"),
                                              "results": results}, args.output)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
