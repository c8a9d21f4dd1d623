"""Smoke test of ``periodic-ds benchmark --quick`` (the whole pipeline, small settings)."""

import json

import pytest

from periodic_ds import datasets


def test_quick_benchmark_writes_every_section(tmp_path):
    try:
        datasets.data_dir()
    except FileNotFoundError:
        pytest.skip("shared data folder not present: the benchmark runs on the shared datasets")
    from periodic_ds.benchmark import run

    report = run(tmp_path, quick=True, jobs=2, progress=False)
    text = report.read_text()
    for heading in ("Table II", "Phase-free", "Timings", "Fig. 3", "Fig. 5", "Table I", "Fig. 6"):
        assert heading in text, heading
    for fig in ("ablation.png", "noise.png", "overlay.png", "gallery/RShape/energy.png"):
        assert (tmp_path / fig).stat().st_size > 1000, fig
    results = json.loads((tmp_path / "results.json").read_text())
    for key in ("RShape/ours", "RShape/dmp", "RShape/gp", "star2/paper", "mu1/0.3", "noise/0.03"):
        r = results[key]
        assert r["rmse"] >= 0 and 0 <= r["basin_coverage"] <= 1, key


def test_speed_benchmark_runtime_section_runs(small_model):
    """The speed benchmark's run-time section on a small model (one repeat): positive times, and each figure in
    yardsticks is the yardstick over the time (a yardstick of 1 ms here)."""
    from periodic_ds.benchmark import _speed

    out = _speed.bench_runtime(small_model.system_, 1e-3, repeats=1, echo=lambda line: None)
    for key in ("velocity_1", "velocity_1_torch", "grid_200", "rollout_16x3000"):
        assert out[key]["min_s"] > 0, key
    assert out["velocity_1_S_over"] == pytest.approx(1e-3 / out["velocity_1"]["min_s"])
    assert out["grid_200_S_multiple"] == pytest.approx(40000 * 1e-3 / out["grid_200"]["min_s"])
