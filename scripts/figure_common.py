"""What the figure scripts share: running a scenario with and without arm contacts, saving a figure
with its numbers, and recording a scenario's run in Meshcat as a self-contained HTML file."""

import copy
import json
from pathlib import Path

from wallbounce.sim.simulation import run_scenario

ROOT = Path(__file__).resolve().parent.parent


def both_ways(base, simulate) -> tuple[dict, dict]:
    """Runs `simulate(scenario)` -> (numbers, curves) on copies of `base` with arm contacts on
    ("bi_level") and off ("ball_drive_only"), printing each one's numbers; returns ({label: numbers},
    {label: curves})."""
    results, curves = {}, {}
    for label, arm_contacts in (("bi_level", True), ("ball_drive_only", False)):
        scenario = copy.deepcopy(base)
        scenario.arm_contacts = arm_contacts
        results[label], curves[label] = simulate(scenario)
        print(label, json.dumps(results[label], indent=1), flush=True)
    return results, curves


def record(scenario, name: str) -> str:
    """Runs `scenario` with Meshcat on and writes runs/NAME/recording.html (with the run's diagram and
    summary beside it); returns the recording's path."""
    scenario = copy.deepcopy(scenario)
    scenario.visualization.meshcat = True
    return run_scenario(scenario, ROOT / "runs" / name, progress=False).html


def save(figure, numbers: dict, output_dir: Path, name: str, dpi: int = 110) -> None:
    """Writes OUTPUT_DIR/NAME.png (the laid-out figure) and NAME.json (the numbers)."""
    figure.tight_layout()
    output_dir.mkdir(parents=True, exist_ok=True)
    figure.savefig(output_dir / f"{name}.png", dpi=dpi)
    (output_dir / f"{name}.json").write_text(json.dumps(numbers, indent=2))
    print(f"wrote {output_dir / f'{name}.png'}")
