"""Every script in examples/ (the documentation's gallery) runs to the end at tiny settings and prints something.

The gallery runs them at the settings they show; here ``PERIODIC_DS_EXAMPLE_QUICK=1`` shrinks the training
steps and durations, so that the test checks that the code runs, not what it finds.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
#: the extra each example needs beyond the package's dependencies (import name)
NEEDS = {
    "simulated_robot.py": ("mujoco", "pybullet_data"),
    "tune_with_a_shared_study.py": ("optuna",),
}
SCRIPTS = sorted(p.name for p in EXAMPLES.glob("*.py"))


def test_the_gallery_has_at_least_six_examples_each_with_a_title():
    assert len(SCRIPTS) >= 6
    for name in SCRIPTS:
        text = (EXAMPLES / name).read_text()
        title, underline = text.split('"""')[1].strip().splitlines()[:2]
        assert title and set(underline) == {"="} and len(underline) >= len(title), name  # sphinx-gallery's header
    assert (EXAMPLES / "GALLERY_HEADER.rst").exists()


@pytest.mark.parametrize("name", SCRIPTS)
def test_example_runs(name, tmp_path):
    for module in NEEDS.get(name, ()):
        pytest.importorskip(module)
    env = dict(os.environ, MPLBACKEND="Agg", PERIODIC_DS_THREADS="1", OMP_NUM_THREADS="1",
               PERIODIC_DS_EXAMPLE_QUICK="1")
    out = subprocess.run([sys.executable, str(EXAMPLES / name)], capture_output=True, text=True, timeout=600,
                         env=env, cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip(), "the example printed nothing"
