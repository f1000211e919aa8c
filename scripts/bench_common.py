"""Shared by the benchmark scripts: a machine description and the JSON they write."""

import json
import os
import platform
import statistics
from pathlib import Path

RESULTS_DIR = Path(__file__).resolve().parent.parent / "docs" / "benchmarks"


def summarize(samples: list[float]) -> dict:
    """Median, p90, p99, max, min and count of a list of samples."""
    ordered = sorted(samples)

    def percentile(p):
        return ordered[min(len(ordered) - 1, int(round(p / 100 * (len(ordered) - 1))))]

    return {"median": statistics.median(ordered), "p90": percentile(90), "p99": percentile(99),
            "max": ordered[-1], "min": ordered[0], "count": len(ordered)}


def write_results(name: str, results: dict, output: Path | None = None) -> Path:
    """Writes results plus the machine they were measured on to docs/benchmarks/NAME.json (or output)."""
    from importlib.metadata import version

    path = Path(output) if output else RESULTS_DIR / f"{name}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    machine = {"cpus": os.cpu_count(), "python": platform.python_version(), "machine": platform.machine(),
               "drake": version("drake")}
    path.write_text(json.dumps({"benchmark": name, "machine": machine, **results}, indent=2))
    return path
