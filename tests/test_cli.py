"""The command-line interface, end to end with tiny settings."""

import json
import re
import warnings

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
    # the end of fit says what was read, what was kept, the verdict and the settled loop's distance
    lines = res.output.splitlines()
    (read,) = [line for line in lines if line.startswith("read ")]
    assert f"read {data}: 160 samples of 2-D positions (data units), no time column: dt 0.02 s assumed" in read
    assert sum(line.startswith("warning: ") and "assumed dt = 0.02 s" in line for line in lines) == 1
    assert any(line.startswith("laps: ") for line in lines)
    (energy,) = [line for line in lines if line.startswith("energy: ")]
    trained = PeriodicDS.load(model).training_
    kept = trained["kept_attempt"]
    assert ("flow energy" if trained["energy"] == "flow" else "paper's energy") in energy
    assert f"candidate {kept + 1} of the {trained['attempts']} trained" in energy or trained["attempts"] == 1
    for j, why in enumerate(trained["attempt_misses"]):  # every dropped candidate is named with its reason
        assert (f"candidate {j + 1} " in res.output and why in res.output) if j != kept and why else True
    (verdict,) = [line for line in lines if line.startswith("verdict: ")]
    assert verdict.startswith("verdict: pass") == (not trained["attempt_misses"][kept])
    (settled,) = [line for line in lines if line.startswith("settled loop: ")]
    found = re.search(r"mean distance ([\d.]+)% / worst ([\d.]+)% of the diagonal", settled)
    mean, worst = (float(v) for v in found.groups())
    assert 0 <= mean <= worst
    res = runner.invoke(app, ["rollout", str(model), "--start", "0,0;2,1", "--t-max", "1"])
    assert res.exit_code == 0 and res.output.count("start") == 2, res.output
    res = runner.invoke(app, ["rollout", str(model), "--start", "0 0; 2 1", "--t-max", "1"])  # spaces too
    assert res.exit_code == 0 and res.output.count("start") == 2, res.output
    for start, phrase in [("0,0,0", "the point '0,0,0' has 3 coordinate(s), but the model is 2-D: give 'x,y'"),
                          ("a,b", "'a,b' is not a point; give 'x,y'")]:
        res = runner.invoke(app, ["rollout", str(model), "--start", start])
        assert res.exit_code == 2 and phrase in res.output and "Traceback" not in res.output, res.output
    paths = tmp_path / "paths.npy"
    res = runner.invoke(app, ["rollout", str(model), "--start", "0,0", "--t-max", "1", "-o", str(paths)])
    assert res.exit_code == 0 and np.load(paths).shape == (1, 51, 2)
    res = runner.invoke(app, ["evaluate", str(model), "--basin", "2", "-o", str(tmp_path / "ev.json")])
    assert res.exit_code == 0, res.output
    ev = json.loads((tmp_path / "ev.json").read_text())
    assert {"rmse", "sea", "loop_mean_rel", "frechet", "dtw", "period_error", "basin_coverage"} <= set(ev)
    assert "verdict:" in res.output and "data units²" in res.output and "swept error area" in res.output
    res = runner.invoke(app, ["plot", str(model), "-o", str(tmp_path / "figs"), "--t-max", "2"])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "figs" / "vector_field.png").exists() and (tmp_path / "figs" / "panel.png").exists()
    res = runner.invoke(app, ["plot", str(model), "-o", str(tmp_path / "named"), "--t-max", "1", "--data",
                              str(data), "--units", "m"])
    assert res.exit_code == 0 and "panel.png" in res.output, res.output
    res = runner.invoke(app, ["plot", str(model), "-o", str(tmp_path / "x"), "--data", str(tmp_path / "no.csv")])
    assert res.exit_code == 2 and "error" in res.output
    res = runner.invoke(app, ["plot", str(model), "--t-max", "1"])  # no -o: a folder named after the model, beside it
    assert res.exit_code == 0 and (tmp_path / "m-plot" / "panel.png").exists() and "m-plot" in res.output
    assert (tmp_path / "m-plot" / "time.png").exists()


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


def _needs_data():
    try:
        datasets.data_dir()
    except FileNotFoundError:
        pytest.skip("shared data folder not present")


def test_datasets_lists_names_dimensions_sizes_and_units():
    _needs_data()
    res = runner.invoke(app, ["datasets"])
    assert res.exit_code == 0 and "synthetic" in res.output
    rows = {line.split()[0]: line.split() for line in res.output.splitlines()[2:] if line.strip()}
    for name in ("RShape", "U_shape", "circle"):
        demo = datasets.load(name)
        assert rows[name][1:3] == [f"{demo.dim}-D", str(demo.n_points)], rows[name]
        assert f"{demo.duration:.1f}" in rows[name]
    assert rows["RShape"][6:8] == ["drawing", "units"] and rows["U_shape"][6] == "m"  # after "16.7 s"


def test_a_dataset_name_in_another_case_is_said(tmp_path, monkeypatch):
    _needs_data()
    seen = _capture_fit(monkeypatch)
    res = runner.invoke(app, ["fit", "Rshape", "-o", str(tmp_path / "m.safetensors")])
    assert seen and seen[0].name == "RShape"
    assert "note: 'Rshape' read as the dataset 'RShape'" in res.output
    assert "read dataset RShape" in res.output and "drawing units" in res.output


def test_no_help_shows_a_type_tag_on_a_flag():
    import typer.main

    commands = typer.main.get_command(app).commands
    assert {"fit", "plot", "simulate", "app", "benchmark"} <= set(commands)
    for name in commands:
        res = runner.invoke(app, [name, "--help"], terminal_width=120)
        assert res.exit_code == 0 and "<bool>" not in res.output, (name, res.output)
    res = runner.invoke(app, ["fit", "--help"], terminal_width=120)
    assert "--quiet " in res.output and "--no-quiet" not in res.output


def test_library_warnings_are_one_line_messages_in_the_cli_and_warnings_in_the_api(tmp_path, monkeypatch):
    """A warning raised during the fit (here: the quick check's, and scikit-learn's GP optimiser's) is printed as
    one "warning:" line, without the file, line number and source line that Python's warning display shows."""
    from sklearn.exceptions import ConvergenceWarning

    import periodic_ds.fit._estimator as estimator

    def noisy(report, terms, kinds):
        warnings.warn("the learned model fails the quick verify checks: critical_points: 2 spurious critical "
                      "point(s). Remedy: a larger n_init", RuntimeWarning, stacklevel=3)
        warnings.warn("The optimal value found for dimension 0 of parameter k1__k2__length_scale is close to the "
                      "specified lower bound 1e-05. Decreasing the bound and calling fit again may find a better "
                      "value.", ConvergenceWarning, stacklevel=2)

    monkeypatch.setattr(estimator, "_warn", noisy)
    demo = datasets.synthetic("ellipse", n_loops=2, points_per_loop=80)
    data = tmp_path / "ellipse.csv"
    np.savetxt(data, demo.positions, delimiter=",")
    res = runner.invoke(app, ["fit", str(data), "-o", str(tmp_path / "m.safetensors"), "--epochs", "20",
                              "--n-init", "1", "--dt", "0.02", "--quiet"])
    assert res.exit_code == 0, res.output
    warned = [line for line in res.output.splitlines() if line.startswith("warning: ")]
    assert warned == ["warning: the learned model fails the quick verify checks: critical_points: 2 spurious "
                      "critical point(s). Remedy: a larger n_init",
                      "warning: scikit-learn's GP fit: The optimal value found for dimension 0 of parameter "
                      "k1__k2__length_scale is close to the specified lower bound 1e-05 (ConvergenceWarning; the "
                      "fitted field is still used)"]
    for leak in ("RuntimeWarning:", "cli.py", "warnings.warn(", "UserWarning"):
        assert leak not in res.output
    with pytest.warns(RuntimeWarning, match="fails the quick verify checks"):  # the API keeps them as warnings
        PeriodicDS(epochs=5, n_init=1, gp_max_points=60, random_state=0).fit(demo)


def _capture_fit(monkeypatch):
    """Replace PeriodicDS.fit by a recorder that stops the command (no training): returns the list it fills."""
    seen = []

    def fake_fit(self, demos, y=None):
        seen.extend(demos)
        raise ValueError("stopped before training")

    monkeypatch.setattr(PeriodicDS, "fit", fake_fit)
    return seen


def test_fit_file_options_reach_the_loader(tmp_path, monkeypatch):
    seen = _capture_fit(monkeypatch)
    t = np.arange(300) * 0.01
    pos = np.c_[50 * np.cos(2 * np.pi * t / 1.5), 30 * np.sin(2 * np.pi * t / 1.5)]  # millimetres, 100 Hz
    data = tmp_path / "named.csv"
    np.savetxt(data, np.c_[pos[:, 1], pos[:, 0], t], delimiter=",", header="y,x,stamp", comments="")
    res = runner.invoke(app, ["fit", str(data), "-o", str(tmp_path / "m.safetensors"), "--columns", "x,y",
                              "--time-column", "stamp", "--units", "mm", "--velocity", "savgol"])
    assert res.exit_code == 2 and "stopped before training" in res.output, res.output
    (demo,) = seen
    np.testing.assert_allclose(demo.positions, pos / 1000)
    assert demo.dt == pytest.approx(0.01) and demo.meta["units"] == "m" and demo.meta["velocity"] == "savgol"
    seen.clear()
    bare = tmp_path / "xy.txt"
    np.savetxt(bare, pos)
    res = runner.invoke(app, ["fit", str(bare), "-o", str(tmp_path / "m.safetensors"), "--dt", "0.01",
                              "--columns", "1,0", "--time-column", "none"])
    assert res.exit_code == 2 and "warning" not in res.output, res.output
    assert seen[0].dt == 0.01
    np.testing.assert_array_equal(seen[0].positions, pos[:, ::-1])


def test_fit_warns_about_an_assumed_dt_and_names_bad_options(tmp_path, monkeypatch):
    seen = _capture_fit(monkeypatch)
    data = tmp_path / "xy.txt"
    t = np.arange(300) * 0.01
    np.savetxt(data, np.c_[np.cos(4 * t), np.sin(4 * t)])
    res = runner.invoke(app, ["fit", str(data), "-o", str(tmp_path / "m.safetensors")])
    assert "warning:" in res.output and "assumed dt = 0.02 s" in res.output and "--dt" in res.output
    assert seen and seen[0].dt == 0.02
    for args, phrase in [(["--units", "inch"], "units must be one of"),
                         (["--nan", "skip"], "nan must be one of"),
                         (["--columns", "x,y"], "no header line"),
                         (["--velocity", "spline"], "velocity must be one of")]:
        res = runner.invoke(app, ["fit", str(data), "-o", str(tmp_path / "m.safetensors"), *args])
        assert res.exit_code == 2 and phrase in res.output, (args, res.output)


def test_missing_files_and_names_on_the_command_line(tmp_path):
    res = runner.invoke(app, ["fit", str(tmp_path / "missing.csv"), "-o", str(tmp_path / "m.safetensors")])
    assert res.exit_code == 2 and "no such file:" in res.output and "unknown dataset" not in res.output
    res = runner.invoke(app, ["fit", "nosuchthing", "-o", str(tmp_path / "m.safetensors")])
    assert res.exit_code == 2 and "neither a file" in res.output and "bundled dataset" in res.output


@pytest.mark.parametrize("command", ["fit", "tune", "simulate"])
def test_commands_that_read_a_demonstration_take_the_file_options(command):
    res = runner.invoke(app, [command, "--help"], terminal_width=200)
    assert res.exit_code == 0
    for option in ("--dt", "--time-column", "--columns", "--units", "--nan", "--velocity"):
        assert option in res.output, (command, option)
