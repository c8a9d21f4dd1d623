"""The command-line interface, end to end with tiny settings."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from periodic_ds import PeriodicDS, datasets
from periodic_ds.cli import app

runner = CliRunner()


def test_demo_writes_model_figures_and_metrics(tmp_path):
    out = tmp_path / "demo"
    res = runner.invoke(app, ["demo", "-o", str(out), "--epochs", "40"])
    assert res.exit_code == 0, res.output
    for name in ("model.safetensors", "panel.png", "energy.png", "vector_field.png", "energy_time.png",
                 "metrics.json"):
        assert (out / name).stat().st_size > 0, name
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics["worst_over_starts"]) >= {"mean", "worst", "coverage_worst", "min_speed"}
    assert (out / "energy.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_fit_rollout_plot(tmp_path):
    demo = datasets.synthetic("ellipse", n_loops=2, points_per_loop=80)
    data = tmp_path / "ellipse.csv"
    np.savetxt(data, demo.positions, delimiter=",")
    model = tmp_path / "m.safetensors"
    res = runner.invoke(app, ["fit", str(data), "-o", str(model), "--epochs", "30", "--quiet"])
    assert res.exit_code == 0, res.output
    assert PeriodicDS.load(model).center_.shape == (2,)
    res = runner.invoke(app, ["rollout", str(model), "--start", "0,0;2,1", "--t-max", "1"])
    assert res.exit_code == 0 and res.output.count("start") == 2, res.output
    paths = tmp_path / "paths.npy"
    res = runner.invoke(app, ["rollout", str(model), "--start", "0,0", "--t-max", "1", "-o", str(paths)])
    assert res.exit_code == 0 and np.load(paths).shape == (1, 51, 2)
    res = runner.invoke(app, ["evaluate", str(model), "--basin", "2", "-o", str(tmp_path / "ev.json")])
    assert res.exit_code == 0, res.output
    ev = json.loads((tmp_path / "ev.json").read_text())
    assert {"rmse", "sea", "loop_mean_rel", "frechet", "dtw", "period_error", "basin_coverage"} <= set(ev)
    res = runner.invoke(app, ["plot", str(model), "-o", str(tmp_path / "figs"), "--t-max", "2"])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "figs" / "vector_field.png").exists() and (tmp_path / "figs" / "panel.png").exists()
    res = runner.invoke(app, ["plot", str(model), "-o", str(tmp_path / "named"), "--t-max", "1", "--data",
                              str(data), "--units", "m"])
    assert res.exit_code == 0 and "panel.png" in res.output, res.output
    res = runner.invoke(app, ["plot", str(model), "-o", str(tmp_path / "x"), "--data", str(tmp_path / "no.csv")])
    assert res.exit_code == 2 and "error" in res.output


def test_fit_3d_laps_option(tmp_path):
    t = np.arange(60) / 60 * 2 * np.pi
    laps = [np.column_stack([2 * np.cos(t), np.sin(t), h * np.sin(t / 2) ** 2]) for h in (0.0, 0.05, 0.3)]
    data = tmp_path / "e3.csv"  # three laps of an ellipse that meet at angle 0 and part in height elsewhere
    np.savetxt(data, np.vstack(laps), delimiter=",")
    for laps, mode in [("auto", "medoid"), ("all", "all")]:
        model = tmp_path / f"{laps}.safetensors"
        res = runner.invoke(app, ["fit", str(data), "-o", str(model), "--epochs", "20", "--quiet", "--laps", laps,
                                     "--n-init", "1"])
        assert res.exit_code == 0, res.output
        m = PeriodicDS.load(model)
        assert m.laps_["mode"] == mode and m.n_features_in_ == 3
        assert ("medoid of 3 laps, samples 60-120" in res.output) == (mode == "medoid")
    res = runner.invoke(app, ["fit", str(data), "-o", str(tmp_path / "x.safetensors"), "--laps", "some"])
    assert res.exit_code == 2 and "laps" in res.output


def test_errors_are_reported_not_raised(tmp_path):
    bad = tmp_path / "bad.txt"
    bad.write_text("1 2\n3 4\n")
    res = runner.invoke(app, ["fit", str(bad), "-o", str(tmp_path / "m.safetensors")])
    assert res.exit_code == 2 and "error" in res.output
    res = runner.invoke(app, ["rollout", str(tmp_path / "missing.safetensors"), "--start", "0,0"])
    assert res.exit_code == 2 and "not found" in res.output


def test_datasets_lists_names():
    try:
        datasets.data_dir()
    except FileNotFoundError:
        pytest.skip("shared data folder not present")
    res = runner.invoke(app, ["datasets"])
    assert res.exit_code == 0 and "RShape" in res.output and "synthetic" in res.output
