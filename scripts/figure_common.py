"""What the figure scripts share: recording a scenario's run in Meshcat as a self-contained HTML file."""

import copy
from pathlib import Path

from wallbounce.simulation import run_scenario

ROOT = Path(__file__).resolve().parent.parent


def record(scenario, name: str) -> str:
    """Runs `scenario` with Meshcat on and writes runs/NAME/recording.html (with the run's diagram and
    summary beside it); returns the recording's path."""
    scenario = copy.deepcopy(scenario)
    scenario.visualization.meshcat = True
    return run_scenario(scenario, ROOT / "runs" / name, progress=False).html
