"""Robustness sweeps: Monte Carlo trials of a scenario, on a process pool or a Dask cluster.

`load_sweep` reads a sweep file (spec), `run_sweep` runs its trials (runner) on an executor
(executors) into an append-only result table (results), one `run_trial` each (trial); `write_report`
turns a table into plots and a JSON summary (report).
"""

from wallbounce.sweep.executors import DaskExecutor, LocalExecutor, SweepTimeout, make_executor
from wallbounce.sweep.report import summarize, write_report
from wallbounce.sweep.results import ResultTable, read_rows
from wallbounce.sweep.runner import SweepOutcome, run_sweep, trial_tasks
from wallbounce.sweep.spec import Distribution, Sweep, SweepError, SweepSpec, load_sweep, parse_sweep
from wallbounce.sweep.trial import TrialTask, apply_parameters, run_trial

__all__ = ["DaskExecutor", "Distribution", "LocalExecutor", "ResultTable", "Sweep", "SweepError", "SweepOutcome",
           "SweepSpec", "SweepTimeout", "TrialTask", "apply_parameters", "load_sweep", "make_executor",
           "parse_sweep", "read_rows", "run_sweep", "run_trial", "summarize", "trial_tasks", "write_report"]
