"""Smoke test of ``periodic-ds benchmark --quick`` (the whole pipeline, small settings)."""

import json

import numpy as np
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


def _shared_data():
    try:
        datasets.data_dir()
    except FileNotFoundError:
        pytest.skip("shared data folder not present: the benchmark runs on the shared datasets")


def test_the_model_folder_gives_the_fitted_model_back(tmp_path):
    """The first call fits and writes the file, the second reads it: the same rollouts, bit for bit, with and
    without the demonstration's clock."""
    _shared_data()
    from periodic_ds.benchmark._data import fitted_model, load_demo

    fitted, fit_s = fitted_model("circle", tmp_path)
    assert fit_s > 0 and (tmp_path / "circle" / "seed0.safetensors").exists()
    loaded, read_s = fitted_model("circle", tmp_path)
    assert read_s == 0.0
    x0 = load_demo("circle").positions[0]
    np.testing.assert_array_equal(loaded.rollout(x0, t_max=2.0, dt=0.01), fitted.rollout(x0, t_max=2.0, dt=0.01))
    clock = fitted.demonstration_clock
    assert loaded.demonstration_clock == clock
    np.testing.assert_array_equal(loaded.rollout(x0, t_max=2.0, dt=0.01, phase_reference=clock),
                                  fitted.rollout(x0, t_max=2.0, dt=0.01, phase_reference=clock))


def test_the_modes_table_marks_each_target_from_the_figures():
    """Hand-made figures on the circle (floor RMSE f): synchronised at 1.04 f meets the 1.05 target, at 1.06 f
    misses it; phase-aligned RMSE and SEA are compared with the DMP's phase-aligned ones."""
    _shared_data()
    from periodic_ds.benchmark._report import _floor_of, _modes_section, _targets

    f = _floor_of("circle")["rmse"]
    dmp = {"rmse": 1.0 * f, "sea": 1.0, "rmse_phase": 0.99 * f, "sea_phase": 1.0}
    ours = {"rmse": 1.2 * f, "sea": 1.0, "rmse_phase": 0.98 * f, "sea_phase": 1.01, "rmse_sync": 1.04 * f,
            "sea_sync": 0.9}
    assert _targets(ours, dmp, f) == "sync≤1.05 ✓, phase RMSE ✓, phase SEA ✗"
    assert _targets({**ours, "rmse_sync": 1.06 * f}, None, f) == "sync≤1.05 ✗, phase RMSE –, phase SEA –"
    text = "\n".join(_modes_section({"circle/ours": ours, "circle/dmp": dmp}, [], ["circle"]))
    assert "1.040×" in text and "sync≤1.05 ✓, phase RMSE ✓, phase SEA ✗" in text
    assert ("Of the 1 datasets with a floor, a DMP and a synchronised replay: ours synchronised is within 1.05× "
            "the floor on 1, has an RMSE no larger than the DMP's on 0 and an SEA no larger on 1; phase-aligned, "
            "ours has the RMSE no larger than the DMP's on 1 and the SEA no larger on 0.") in text


def test_quick_modes_benchmark_writes_the_replay_mode_tables(tmp_path):
    """``periodic-ds benchmark --modes --quick``: the two tables, every measure of both modes, and the diagnostic."""
    _shared_data()
    from periodic_ds.benchmark import run

    report = run(tmp_path, quick=True, jobs=2, progress=False, modes=True)
    text = report.read_text()
    for heading in ("Table II by replay mode", "Every 2-D dataset by replay mode", "clock's timing"):
        assert heading in text, heading
    results = json.loads((tmp_path / "results.json").read_text())["results"]
    for name in ("RShape", "star2"):
        ours, dmp = results[f"{name}/ours"], results[f"{name}/dmp"]
        assert ours["rmse_phase"] <= ours["rmse"] and dmp["rmse_phase"] <= dmp["rmse"]  # the shift 0 is tried
        assert ours["rmse_sync"] > 0 and ours["clock_timed"]["rmse_phase"] > 0 and "rmse_sync" not in dmp
