"""The package installs anywhere: its wheel carries the robot model and the shipped scenarios, and a
non-editable install runs a scenario from a directory outside the checkout.

Slow (a wheel build, a virtual environment, a first import that compiles the numba kernels there):
the virtual environment sees this interpreter's packages (--system-site-packages), so nothing is
downloaded; the wheel is installed into it with --ignore-installed, over any editable install."""

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = """name: installed
duration: 0.05
controller: bilevel
visualization: {meshcat: false}
"""


def _call(arguments, **kwargs):
    done = subprocess.run([str(a) for a in arguments], capture_output=True, text=True, check=False,
                          timeout=1200, **kwargs)
    assert done.returncode == 0, f"{arguments}:\n{done.stdout}\n{done.stderr}"
    return done


@pytest.mark.slow
def test_the_wheel_installs_and_runs_a_scenario_outside_the_checkout(tmp_path):
    # Built from a copy, so that the build's own directories (build/, *.egg-info) stay out of the checkout.
    source = tmp_path / "source"
    shutil.copytree(ROOT, source, ignore=shutil.ignore_patterns(".git", "runs", "build", "*.egg-info", "__pycache__",
                                                                 "docs", "tests"))
    _call([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-w", tmp_path / "dist", source])
    (wheel,) = (tmp_path / "dist").glob("wallbounce-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    for data in ("wallbounce/models/shmoobot.urdf", "wallbounce/diagrams/disturbance_rejection.yaml",
                 "wallbounce/diagrams/hardware.yaml", "wallbounce/diagrams/sweeps/push_survival.yaml",
                 "wallbounce/diagrams/sweeps/scenarios/corridor.yaml", "wallbounce/diagrams/corridor_corner.sdf",
                 "wallbounce/py.typed"):
        assert data in names, data

    venv = tmp_path / "venv"
    _call([sys.executable, "-m", "venv", "--system-site-packages", venv])
    python = venv / "bin" / "python"
    _call([python, "-m", "pip", "install", "--no-deps", "--no-index", "--ignore-installed", wheel])
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "installed.yaml").write_text(SCENARIO)
    environment = {key: value for key, value in os.environ.items() if key != "PYTHONPATH"}
    found = _call([python, "-c", "import wallbounce.model.robot as r, wallbounce.sim.scenario as s; "
                   "print(r.MODEL_PATH); print(s.DEFAULT_SCENARIO)"], cwd=elsewhere, env=environment)
    for path in found.stdout.split():
        assert path.startswith(str(venv)) and Path(path).is_file(), path
    run = _call([venv / "bin" / "wallbounce", "run", "installed.yaml", "--output", "out", "--no-meshcat"],
                cwd=elsewhere, env=environment)
    assert "Done in" in run.stdout
    for written in ("summary.json", "signals.npz", "diagram.dot"):
        assert (elsewhere / "out" / written).is_file(), written
