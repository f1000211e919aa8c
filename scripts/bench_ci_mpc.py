"""Contact-implicit MPC timing: the real-time path per tick in closed loop, and the exact path.

A closed-loop run with the MPC's own model as the plant (SoftContactModelPlant): the robot heads for a
wall 0.7 m ahead at 1 m/s, is asked to hold 0.2 m from its start, and is shoved towards the wall at
t = 3 s and t = 5 s. For N = 20 and N = 50 it records, per tick, the wall time, SQP and QP iterations
and success of the real-time path (one SQP step per tick after a converged first solve). On a few of
the recorded states it then solves the same problem with Ipopt and with SNOPT (warm-started from the
real-time plan, as an MPC would), and once from the cold start. Prints medians, writes
docs/benchmarks/bench_ci_mpc.json.
Usage: python3 scripts/bench_ci_mpc.py [--ticks 100] [--exact-states 3] [--output FILE]
"""

import argparse
import sys
from pathlib import Path

import numpy as np
from pydrake.systems.primitives import TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_common import summarize, write_results  # noqa: E402

from wallbounce import layout, srb  # noqa: E402
from wallbounce.contact_implicit_mpc import ContactImplicitMpc, ContactImplicitProblem  # noqa: E402
from wallbounce.contact_params import ContactParams  # noqa: E402
from wallbounce.environment import BoxFootprint, Environment  # noqa: E402
from wallbounce.model_plant import model_in_the_loop, soft_contact_model_plant  # noqa: E402
from wallbounce.mpc_common import MpcParams, reference_states, warm_start  # noqa: E402
from wallbounce.reference import hold_position  # noqa: E402
from wallbounce.trajectory_optimization import RealTimeSqp, solve_exact  # noqa: E402

REFERENCE = hold_position([0.2, 0.0])


def closed_loop(model, environment, contact, params, ticks):
    x0 = srb.upright_states(model, [0.0, 0.0], [1.0, 0.0])[0]
    push = PiecewisePolynomial.ZeroOrderHold([0, 3.0, 3.2, 5.0, 5.2, 1e3],
                                             np.array([[0, 0], [60, 0], [0, 0], [60, 0], [0, 0], [0, 0]]).T)
    mpc = ContactImplicitMpc(model, environment, contact, params)
    simulator, mpc_context = model_in_the_loop(mpc, soft_contact_model_plant(model, environment, contact, x0),
                                               REFERENCE, push=TrajectorySource(push))
    simulator.Initialize()
    records = []
    for k in range(1, ticks + 1):
        simulator.AdvanceTo((k + 0.5) / params.rate)
        memory = mpc.memory(mpc_context)
        records.append((memory.last_x0.copy(), memory.plan, memory.last_info))
    return records


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--ticks", type=int, default=100)
    parser.add_argument("--exact-states", type=int, default=3)
    parser.add_argument("--output", type=Path)
    args = parser.parse_args()
    model = srb.SrbParameters.from_model()
    environment = Environment([BoxFootprint.from_segment((0.75, -1.5), (0.75, 1.5), 0.1, 2.0)])
    contact = ContactParams()
    results = {}
    for n in (20, 50):
        params = MpcParams(num_intervals=n)
        records = closed_loop(model, environment, contact, params, args.ticks)
        infos = [info for _, _, info in records]
        row = {
            "ticks": len(records),
            "tick_ms": summarize([1e3 * i.solve_time for i in infos]),
            "sqp_iterations": summarize([i.iterations for i in infos]),
            "qp_iterations": summarize([i.qp_iterations for i in infos]),
            "success_rate": float(np.mean([i.success for i in infos])),
            "max_normal_force": float(max(p.normal_forces.max() for _, p, _ in records)),
            "exact": {},
        }
        print(f"N = {n}: real-time tick {row['tick_ms']['median']:.1f} ms median, p90 {row['tick_ms']['p90']:.1f}, "
              f"p99 {row['tick_ms']['p99']:.1f}, max {row['tick_ms']['max']:.1f}; success {row['success_rate']:.2f}; "
              f"QP iterations {row['qp_iterations']['median']:.0f}", flush=True)
        if n == 20:
            chosen = np.linspace(0, len(records) - 1, args.exact_states).astype(int)
            for solver in ("snopt", "ipopt"):
                entries = []
                for k in chosen:
                    x0, plan, info = records[k]
                    problem = ContactImplicitProblem(model, environment, contact, params)
                    problem.set_reference(reference_states(REFERENCE, plan.times, x0[layout.YAW]))
                    _, _, exact = solve_exact(problem, x0, plan.states, plan.inputs[:-1], solver, max_iterations=300)
                    entries.append({"tick": int(k), "seconds": exact.solve_time, "status": exact.status,
                                    "cost": exact.cost, "real_time_cost": info.cost})
                    print(f"  {solver} at tick {k}: {exact.solve_time:.1f} s, {exact.status}, cost {exact.cost:.2f} "
                          f"(real-time {info.cost:.2f})", flush=True)
                row["exact"][solver] = {"warm_started": entries,
                                        "seconds": summarize([e["seconds"] for e in entries])}
            # Cold start at the first state: real-time path to convergence against both NLP solvers.
            x0, plan, _ = records[0]
            problem = ContactImplicitProblem(model, environment, contact, params)
            problem.set_reference(reference_states(REFERENCE, plan.times, x0[layout.YAW]))
            guess = warm_start(None, plan.times, x0, problem.num_inputs, problem)
            _, _, converged = RealTimeSqp(problem, params.sqp).solve_to_convergence(x0, *guess, tolerance=1e-5)
            cold = {"real_time_converged": {"seconds": converged.solve_time, "cost": converged.cost,
                                            "iterations": converged.iterations}}
            for solver in ("snopt", "ipopt"):
                _, _, exact = solve_exact(problem, x0, *guess, solver, max_iterations=300)
                cold[solver] = {"seconds": exact.solve_time, "cost": exact.cost, "status": exact.status}
            row["cold_start"] = cold
            print("  cold start:", cold, flush=True)
        results[f"N{n}"] = row
    path = write_results("bench_ci_mpc", {"budget_ms": 1e3 / 15, "paper_ms": 10.99, "results": results},
                         args.output)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
