"""periodic_ds.verify: the checks, the report, the figure and the CLI command."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from periodic_ds.plotting import plot_verify, write_verify
from periodic_ds.verify import (
    CHECKS,
    QUICK_CHECKS,
    VerifyReport,
    _direction_agreement,
    critical_points,
    level_set_curves,
    quick_check,
    verify,
)


class TwoWellModel:
    """An analytic stand-in for a fitted model with known defects.

    ``V = |x|² |x − p|² / |p|²`` vanishes at the centre *and* at ``p``
    (positivity fails), has a saddle half-way, and the level set ``V = c``
    splits into two loops.  The correction is feasible everywhere and the
    velocity is zero (grid checks only).
    """

    def __init__(self, p=(0.4, 0.0), level=0.004):
        self.p = np.asarray(p, float)
        self.center = np.zeros(2)
        self.level = level
        self.max_speed = 1.0
        self.dt = 0.02
        self.period = 200 * self.dt
        self.n_features = 2
        th = np.linspace(0, 2 * np.pi, 200, endpoint=False)
        self.demonstrations = [np.c_[0.3 * np.cos(th), 0.3 * np.sin(th)]]

    def energy(self, x):
        x = np.asarray(x, float)
        return (x ** 2).sum(-1) * ((x - self.p) ** 2).sum(-1) / (self.p ** 2).sum()

    def energy_gradient(self, x):
        x = np.asarray(x, float)
        a, b = (x ** 2).sum(-1, keepdims=True), ((x - self.p) ** 2).sum(-1, keepdims=True)
        return 2 * (x * b + (x - self.p) * a) / (self.p ** 2).sum()

    def feasible(self, x):
        return np.ones(np.shape(x)[:-1], bool)

    def velocity(self, x):
        return np.zeros(np.shape(x))


def test_fitted_model_full_report(small_model):
    rep = verify(small_model, grid=60, basin=3, n_rays=24, ray_points=80)
    assert isinstance(rep, VerifyReport)
    assert [c.name for c in rep.checks] == list(CHECKS)
    assert rep["bounded"].passed and rep["positive"].passed
    for c in rep.checks:
        assert set(c.to_dict()) == {"name", "passed", "value", "threshold", "message", "details"}
        assert c.message
    d = rep.to_dict()
    json.dumps(d)  # JSON-ready
    json.dumps(rep.to_dict(arrays=True))
    assert d["passed"] == rep.passed and d["failed"] == rep.failed
    assert rep.verdict.startswith("PASSED" if rep.passed else "FAILED")
    assert rep.basin_starts.shape == (9, 2) and rep.basin_ok.shape == (9,)
    assert rep.V.shape == rep.infeasible.shape == (60, 60)
    assert "verdict:" in rep.table()
    # the bean is smooth and star-shaped about its inner point: one closed level curve near the data
    assert rep["level_set"].passed, rep["level_set"].message


def test_quick_check_is_the_grid_subset(small_model):
    rep = quick_check(small_model, grid=40)
    assert [c.name for c in rep.checks] == list(QUICK_CHECKS)
    assert rep.basin_starts is None and rep.settled is None


def test_defects_are_found_and_located():
    m = TwoWellModel()
    rep = verify(m, grid=90, basin=0)
    assert not rep["positive"].passed  # V(p) = 0 away from the centre
    assert rep.nonpositive.any() or rep["positive"].value <= 1e-6
    crit = rep.critical
    kinds = dict(zip(map(tuple, np.round(crit["points"], 2)), crit["kind"]))
    assert kinds.get((0.2, 0.0)) == "saddle", kinds
    assert any(k == "min" and abs(x - 0.4) < 0.01 for (x, _), k in kinds.items()), kinds
    assert rep["positive"].details["second_zeros"]
    assert not rep["level_set"].passed  # V = c falls apart into two loops
    assert rep["level_set"].details["n_components"] == 2
    assert rep["feasible"].passed and rep["bounded"].passed
    assert set(rep.failed) >= {"positive", "level_set"}
    assert "FAILED" in rep.verdict


def test_critical_points_of_a_radial_energy_are_none():
    m = TwoWellModel(p=(1e6, 0.0), level=0.09)  # the second well is far away: V ≈ |x|², V = c on the data
    rep = verify(m, grid=50, basin=0)
    assert len(rep.critical["points"]) == 0
    assert rep["critical_points"].passed and rep["positive"].passed and rep["level_set"].passed


def test_critical_points_direct_call():
    m = TwoWellModel()
    xs = np.linspace(-0.6, 0.6, 71)
    X, Y = np.meshgrid(xs, np.linspace(-0.5, 0.5, 41))
    pts = np.stack([X, Y], -1)
    out = critical_points(m, X, Y, m.energy_gradient(pts), V=m.energy(pts), center=m.center, level=m.level,
                          demonstration=m.demonstrations[0])
    assert set(out) == {"points", "kind", "energy", "grad_rel", "loop_distance_rel", "near_loop", "trap"}
    saddle = out["points"][out["kind"] == "saddle"]
    np.testing.assert_allclose(saddle, [[0.2, 0.0]], atol=1e-6)


def test_level_set_curves_closed_circle():
    xs = np.linspace(-2, 2, 81)
    X, Y = np.meshgrid(xs, xs)
    curves = level_set_curves(X, Y, X ** 2 + Y ** 2, 1.0)
    assert len(curves) == 1 and np.allclose(curves[0][0], curves[0][-1])
    assert np.allclose(np.hypot(*curves[0].T), 1.0, atol=2e-3)


def test_direction_agreement():
    th = np.linspace(0, 2 * np.pi, 101)
    demo = np.c_[np.cos(th), np.sin(th)]
    assert _direction_agreement(demo[None], [demo], 0.02) == 1.0
    assert _direction_agreement(demo[None, ::-1], [demo], 0.02) == 0.0


def test_plot_and_files(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rep = verify(TwoWellModel(), grid=40, basin=0)
    fig, ax = plt.subplots()
    plot_verify(ax, rep)
    plt.close(fig)
    js, png = write_verify(rep, tmp_path)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert json.loads(js.read_text())["passed"] is False


def test_bad_arguments(small_model):
    with pytest.raises(ValueError, match="unknown checks"):
        verify(small_model, checks=["nope"])
    with pytest.raises(ValueError, match="grid"):
        verify(small_model, grid=3)
    from periodic_ds import NotFittedError, PeriodicDS

    with pytest.raises(NotFittedError):
        verify(PeriodicDS())


def test_cli_verify(small_model, tmp_path):
    from periodic_ds.cli import app

    path = small_model.save(tmp_path / "m.safetensors")
    res = CliRunner().invoke(app, ["verify", str(path), "-o", str(tmp_path / "v"), "--grid", "40", "--basin", "2"])
    assert res.exit_code in (0, 1), res.output
    data = json.loads((tmp_path / "v" / "verify.json").read_text())
    assert res.exit_code == (0 if data["passed"] else 1)
    assert "verdict:" in res.output and (tmp_path / "v" / "verify.png").stat().st_size > 0
    res = CliRunner().invoke(app, ["verify", str(tmp_path / "missing.safetensors")])
    assert res.exit_code == 2 and "not found" in res.output


def test_progress_names_every_stage_and_changes_nothing(capsys):
    """``progress=True`` draws one bar over the stages that run, on stderr, and gives the same report."""
    from periodic_ds._progress import Stages

    model = TwoWellModel()
    quiet = verify(model, grid=40, basin=0)
    capsys.readouterr()
    shown = verify(model, grid=40, basin=0, progress=True)
    err = capsys.readouterr().err
    assert "verify" in err and "stages" in err and "level set" in err and "rollouts" not in err  # basin=0: none
    assert [(c.name, c.passed, c.value) for c in shown.checks] == [(c.name, c.passed, c.value) for c in quiet.checks]
    with pytest.raises(ValueError, match="unknown stage 'plot'"):
        Stages("x", ["a"], enabled=False).start("plot")


def test_rollouts_use_the_checks_step_and_it_is_resolved(small_model):
    """verify integrates at ``check_dt`` (the fit's checks' step), and halving it changes no start's verdict."""
    from periodic_ds.metrics import check_dt

    report = verify(small_model, grid=40, basin=3, checks=["basin_coverage"])
    assert report.settings["dt"] == check_dt(small_model.system_.period)
    halved = verify(small_model, grid=40, basin=3, checks=["basin_coverage"], dt=report.settings["dt"] / 2)
    np.testing.assert_array_equal(report.basin_ok, halved.basin_ok)
