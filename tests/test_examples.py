"""Every script in examples/ runs to the end at small settings (the same code a user runs, shorter)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
SMALL = {
    "fit_your_csv.py": ["--epochs", "60", "--n-init", "1"],
    "skill_3d.py": ["--epochs", "60", "--n-init", "1"],
    "simulated_robot.py": ["--epochs", "60", "--n-init", "1", "--seconds", "2"],
    "verify_and_tune.py": ["--epochs", "60", "--n-init", "1", "--trials", "2"],
}


def test_every_example_is_listed():
    assert sorted(p.name for p in EXAMPLES.glob("*.py")) == sorted(SMALL)


@pytest.mark.parametrize("name", sorted(SMALL))
def test_example_runs(name, tmp_path):
    if name == "simulated_robot.py":
        pytest.importorskip("mujoco")
        pytest.importorskip("pybullet_data")
    if name == "verify_and_tune.py":
        pytest.importorskip("optuna")
    args = list(SMALL[name])
    if name in ("fit_your_csv.py", "simulated_robot.py"):
        args += ["-o", str(tmp_path / ("model.safetensors" if name == "fit_your_csv.py" else "sim"))]
    env = dict(os.environ, MPLBACKEND="Agg", PERIODIC_DS_THREADS="1", OMP_NUM_THREADS="1")
    out = subprocess.run([sys.executable, str(EXAMPLES / name), *args], capture_output=True, text=True,
                         timeout=600, env=env, cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip(), "the example printed nothing"
