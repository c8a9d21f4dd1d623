"""periodic_ds.tuning: held-out split, scoring, studies (in memory, SQLite, two worker processes)."""

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

optuna = pytest.importorskip("optuna")

from periodic_ds import DemonstrationError, PeriodicDS, datasets  # noqa: E402
from periodic_ds.tuning import SEARCH_SPACE, TuningError, holdout_score, resolve_storage, split_holdout, tune  # noqa: E402

optuna.logging.set_verbosity(optuna.logging.ERROR)  # failed trials are expected in one test
SRC = str(Path(__file__).resolve().parents[1] / "src")
# tiny trials: a few seconds each
TINY = dict(epochs=30, base_params={"gp_max_points": 60}, verify_grid=20, verify_basin=2, t_max=4.0)


@pytest.fixture(scope="module")
def ellipse():
    return datasets.synthetic("ellipse", n_loops=3, points_per_loop=80, noise=0.003)


def test_split_holds_out_the_last_loop(ellipse):
    train, hold = split_holdout(ellipse)
    assert train.n_points == 160 and hold.shape == (81, 2)
    np.testing.assert_array_equal(hold[0], train.positions[-1])
    np.testing.assert_array_equal(train.velocities, ellipse.velocities[:160])
    train, hold = split_holdout(ellipse, fraction=0.5)
    assert train.n_points == 120 and len(hold) == 121
    with pytest.raises(DemonstrationError, match="too short"):
        split_holdout(datasets.synthetic("ellipse", n_loops=1, points_per_loop=30))
    with pytest.raises(DemonstrationError, match="fraction"):
        split_holdout(ellipse, fraction=1.5)


def test_holdout_score_of_a_fitted_model(small_model, rose):
    _, hold = split_holdout(rose)
    res = holdout_score(small_model, [hold], t_max=4.0, verify_grid=0)
    assert set(res) == {"score", "mean_rel", "hausdorff_rel", "penalty", "failed"}
    assert 0 <= res["mean_rel"] <= res["hausdorff_rel"] < 0.1
    assert res["penalty"] == 0 and res["failed"] == []


def test_tune_in_memory(ellipse):
    res = tune(ellipse, n_trials=2, storage="memory", random_state=1, **TINY)
    assert res.n_complete + res.n_pruned == 2 and res.n_failed == 0
    assert set(SEARCH_SPACE) <= set(res.best_params) and res.best_params["level"] == 1.0
    assert res.best_params["gp_max_points"] == 60 and "epochs" not in res.best_params
    assert np.isfinite(res.best_value) and res.best_value > 0
    assert isinstance(res.model(epochs=5), PeriodicDS)
    json.dumps(res.to_dict())


def test_failed_trials_are_recorded_not_raised(ellipse, tmp_path):
    with pytest.raises(TuningError, match="tangential"):
        tune(ellipse, n_trials=2, storage=tmp_path / "t.db", epochs=5,
             base_params={"tangential": "sideways"}, verify_grid=0)
    study = optuna.load_study(study_name="periodic-ds", storage=f"sqlite:///{tmp_path / 't.db'}")
    assert [t.state.name for t in study.trials] == ["FAIL", "FAIL"]
    assert all("tangential" in t.user_attrs["error"] for t in study.trials)


def test_storage_forms(tmp_path):
    _, url = resolve_storage(tmp_path / "a.db")
    assert url == f"sqlite:///{(tmp_path / 'a.db').resolve()}"
    _, url = resolve_storage("sqlite:///" + str(tmp_path / "b.db"))
    assert url.endswith("b.db")
    assert resolve_storage("memory")[1] == "memory"


def test_two_worker_processes_share_one_sqlite_study(tmp_path):
    db = tmp_path / "shared.db"
    resolve_storage(db)  # create the schema once, as a first worker would
    env = dict(os.environ, PYTHONPATH=SRC + os.pathsep + os.environ.get("PYTHONPATH", ""), MPLBACKEND="Agg",
               PERIODIC_DS_THREADS="1")
    cmd = [sys.executable, "-m", "periodic_ds.tuning", "--data", "synthetic:ellipse", "--storage", str(db),
           "--study", "two-workers", "--trials", "2", "--epochs", "30", "--base", '{"gp_max_points": 60}',
           "--verify-grid", "20", "--verify-basin", "0", "--worker"]
    t0 = time.perf_counter()
    procs = [subprocess.Popen(cmd + ["--seed", str(seed)], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True) for seed in (1, 2)]
    outs = [p.communicate(timeout=170) for p in procs]
    assert all(p.returncode == 0 for p in procs), outs
    study = optuna.load_study(study_name="two-workers", storage=f"sqlite:///{db}")
    trials = study.get_trials(deepcopy=False)
    assert len(trials) == 4
    assert not [t for t in trials if t.state.name == "FAIL"], [t.user_attrs.get("error") for t in trials]
    workers = {t.user_attrs["worker"] for t in trials}
    assert len(workers) == 2, workers
    assert {p.pid for p in procs} == {int(w.rsplit(":", 1)[1]) for w in workers}
    print(f"two workers: {time.perf_counter() - t0:.1f} s")


def test_cli_tune_writes_best_params(tmp_path):
    from typer.testing import CliRunner

    from periodic_ds.cli import app

    data = tmp_path / "ellipse.csv"
    np.savetxt(data, datasets.synthetic("ellipse", n_loops=3, points_per_loop=80).positions, delimiter=",")
    out = tmp_path / "tune"
    res = CliRunner().invoke(app, ["tune", str(data), "--trials", "1", "--epochs", "20", "-o", str(out),
                                   "--base", '{"gp_max_points": 60}', "--verify-basin", "0"])
    assert res.exit_code == 0, res.output
    best = json.loads((out / "best_params.json").read_text())
    assert set(SEARCH_SPACE) <= set(best)
    assert (out / "tune.db").exists() and json.loads((out / "tune_result.json").read_text())["n_complete"] == 1
    res = CliRunner().invoke(app, ["tune", str(tmp_path / "missing.csv"), "-o", str(out)])
    assert res.exit_code == 2


def test_first_trial_of_a_new_study_is_the_defaults(rose, tmp_path):
    """Every new study starts from the estimator's defaults (so tuning matches or improves on them)."""
    pytest.importorskip("optuna")
    from periodic_ds import PeriodicDS
    from periodic_ds.tuning import SEARCH_SPACE, tune

    res = tune(rose, n_trials=1, storage="memory", epochs=40, random_state=0,
               base_params={"n_init": 1, "gp_max_points": 80})
    defaults = PeriodicDS().get_params()
    assert res.trials[0]["params"] == {k: defaults[k] for k in SEARCH_SPACE}


def test_fit_tuned_fits_a_clone_with_the_tuned_hyperparameters(rose):
    """``fit_tuned`` searches, then fits a clone with (and keeps) the chosen values; the estimator is untouched."""
    pytest.importorskip("optuna")
    from periodic_ds import PeriodicDS
    from periodic_ds.tuning import SEARCH_SPACE, fit_tuned

    base = PeriodicDS(epochs=60, n_init=1, gp_max_points=80, random_state=0)
    before = base.get_params()
    m = fit_tuned(rose, base, n_trials=3, random_state=0)
    assert base.get_params() == before and not hasattr(base, "system_") and m is not base
    assert m.tuning_["n_complete"] + m.tuning_["n_pruned"] + m.tuning_["n_failed"] == 3
    params = m.get_params()
    assert {k: params[k] for k in SEARCH_SPACE} == {k: m.tuning_["best_params"][k] for k in SEARCH_SPACE}
    assert np.isfinite(m.velocity(m.demonstrations_[0][:5])).all()
