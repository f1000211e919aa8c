"""Running a sweep: the trials the result table lacks, on an executor, each row written as it finishes."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
import time
import uuid
from pathlib import Path

from wallbounce.sweep.executors import LocalExecutor
from wallbounce.sweep.results import ResultTable
from wallbounce.sweep.spec import Sweep
from wallbounce.sweep.trial import TrialTask, run_trial


@dataclasses.dataclass
class SweepOutcome:
    """What one `run_sweep` call did: the trials it ran and those the table already held."""

    ran: list[int]
    skipped: list[int]
    elapsed: float  # s, from the first submission to the last row

    @property
    def trials_per_minute(self) -> float:
        return 60.0 * len(self.ran) / self.elapsed if self.ran and self.elapsed > 0 else 0.0


def trial_tasks(sweep: Sweep, trials) -> list[TrialTask]:
    """The tasks of the given trial indices."""
    return [TrialTask(i, sweep.base_yaml, sweep.source, sweep.parameters(i), sweep.spec.success) for i in trials]


def run_sweep(sweep: Sweep, output: str | Path, executor=None, trials: int | None = None,
              progress: bool = True, trial_function=run_trial) -> SweepOutcome:
    """Runs trials 0 .. n-1 (n: `trials`, default the spec's) that `output`'s table does not hold yet,
    on `executor` (default: a LocalExecutor), appending each row as it arrives. `trial_function` is
    for tests (a module-level function of a TrialTask returning a row)."""
    n = sweep.spec.trials if trials is None else trials
    executor = executor or LocalExecutor()
    meta = {"name": sweep.spec.name, "fingerprint": sweep.fingerprint(), "scenario": sweep.source}
    session, code = uuid.uuid4().hex[:8], code_version()
    with ResultTable(output, meta) as table:
        done = table.completed()
        skipped = [i for i in range(n) if i in done]
        todo = [i for i in range(n) if i not in done]
        start = time.perf_counter()
        ran, failed = [], 0
        bar = _progress_bar(n, len(skipped), sweep.spec.name, progress)
        try:
            if todo:
                with executor:
                    for row in executor.map_unordered(trial_function, trial_tasks(sweep, todo),
                                                      timeout=sweep.spec.trial_timeout):
                        row["run"].update(executor=executor.name, session=session, code=code)
                        table.append(row)
                        ran.append(row["trial"])
                        failed += not row["success"]
                        bar.set_postfix(failed=failed, refresh=False)
                        bar.update(1)
        finally:
            bar.close()
        return SweepOutcome(ran, skipped, time.perf_counter() - start)


def code_version() -> str | None:
    """The git commit of the package's checkout (with "+dirty" for uncommitted changes), or None when
    it is not a git checkout: which code produced a row."""
    from wallbounce.sweep.executors import PACKAGE_ROOT

    try:
        commit = subprocess.run(["git", "-C", PACKAGE_ROOT, "rev-parse", "HEAD"], capture_output=True,
                                text=True, timeout=10)
        status = subprocess.run(["git", "-C", PACKAGE_ROOT, "status", "--porcelain", "--untracked-files=no"],
                                capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.TimeoutExpired):
        return None
    if commit.returncode != 0:
        return None
    return commit.stdout.strip() + ("+dirty" if status.stdout.strip() else "")


def _progress_bar(total: int, initial: int, name: str, enabled: bool):
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, desc=name, unit="trial", file=sys.stderr, disable=not enabled,
                dynamic_ncols=True)
