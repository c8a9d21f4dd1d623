"""Tests of periodic_ds.datasets: Demonstration, loaders, approach trimming, synthetic."""

from __future__ import annotations

import math
import re
import warnings
import zipfile

import numpy as np
import pytest

from periodic_ds import datasets as D
from periodic_ds.datasets import (
    DatasetNotFoundError,
    Demonstration,
    DemonstrationError,
)

ALL_NAMES = {
    "RShape", "SShape", "OShape", "IShape", "IShape_3demos", "circle", "rectangle",
    "star", "star2", "unregular", "tra3d_1", "tra3d_2", "Z_shape", "J_shape",
    "U_shape", "T_shape",
}
# raw rows and default dimension (README of the shared folder)
RAW = {
    "RShape": (838, 2), "SShape": (201, 2), "OShape": (202, 2), "IShape": (638, 2),
    "circle": (999, 2), "rectangle": (999, 2), "star": (999, 2), "unregular": (999, 2),
    "star2": (848, 2), "tra3d_1": (1499, 3), "tra3d_2": (1499, 3),
    "Z_shape": (6000, 2), "J_shape": (6000, 2), "U_shape": (6000, 3), "T_shape": (6000, 3),
}
ROBOT = ["circle", "rectangle", "star", "unregular", "tra3d_1", "tra3d_2",
         "Z_shape", "J_shape", "U_shape", "T_shape"]
ZJUT = ["Z_shape", "J_shape", "U_shape", "T_shape"]


def _shared_folder():
    try:
        return D.data_dir()
    except DatasetNotFoundError as exc:
        return exc


_FOLDER = _shared_folder()
needs_data = pytest.mark.skipif(
    isinstance(_FOLDER, Exception),
    reason=f"shared data folder not found ({_FOLDER}); set PERIODIC_DS_DATA",
)


def _loop_demo(n_loops=3, ppl=100, dt=0.02):
    t = np.arange(n_loops * ppl) * dt
    w = 2 * np.pi / (ppl * dt)
    pos = np.c_[np.cos(w * t), 0.6 * np.sin(w * t)]
    vel = np.c_[-w * np.sin(w * t), 0.6 * w * np.cos(w * t)]
    return pos, vel, t


def _diag(x):
    return float(np.linalg.norm(np.ptp(x, axis=0)))


def _on_loop(pos, window):
    """Distance from pos[0] to the trajectory beyond its own neighbours, / diagonal."""
    return float(np.linalg.norm(pos[window:] - pos[0], axis=1).min()) / _diag(pos)


# --------------------------------------------------------------------------
# real data
# --------------------------------------------------------------------------


@needs_data
def test_available_lists_every_file_sorted():
    names = D.available()
    assert set(names) == ALL_NAMES
    assert names == sorted(names, key=str.casefold)


@needs_data
@pytest.mark.parametrize("name", sorted(ALL_NAMES))
def test_every_dataset_loads(name):
    out = D.load(name)
    demos = out if isinstance(out, list) else [out]
    for demo in demos:
        assert isinstance(demo, Demonstration)
        assert demo.positions.dtype == np.float64
        assert np.isfinite(demo.positions).all() and np.isfinite(demo.velocities).all()
        assert demo.velocities.shape == demo.positions.shape
        assert demo.dt > 0 and np.all(np.diff(demo.times) > 0)
        assert demo.n_points >= 20
    if name in RAW:
        n, d = RAW[name]
        raw = D.load(name, drop_approach=None, subsample=1)
        assert raw.positions.shape == (n, d)
        assert out.dim == d


@needs_data
def test_star2_is_one_demonstration_and_ishape_3demos_a_list():
    star2 = D.load("star2", drop_approach=False)
    assert isinstance(star2, Demonstration)
    assert star2.positions.shape == (848, 2)
    demos = D.load("IShape_3demos")
    assert isinstance(demos, list) and len(demos) == 3
    assert all(d.positions.shape == (213, 2) for d in demos)


@needs_data
def test_given_velocities_and_time_column_are_used():
    root = D.data_dir()
    table = np.loadtxt(root / "franka_2d" / "circle.txt")
    circle = D.load("circle", drop_approach=None, xy_only=False)
    np.testing.assert_array_equal(circle.positions, table[:, :3])
    np.testing.assert_array_equal(circle.velocities, table[:, 3:])
    assert circle.dt == 0.02
    z = np.loadtxt(root / "franka_zjut" / "Z_shape.txt")
    raw = D.load("Z_shape", drop_approach=None, subsample=1, xy_only=False)
    np.testing.assert_array_equal(raw.times, z[:, 0])
    np.testing.assert_array_equal(raw.velocities, z[:, 4:])
    assert raw.dt == pytest.approx(np.median(np.diff(z[:, 0])))
    assert 0.007 < raw.dt < 0.008
    # default preparation of the paper: drop the approach, keep every 5th row
    prepared = D.load("Z_shape", drop_approach=500)
    np.testing.assert_array_equal(prepared.positions, z[500::5, 1:3])
    assert prepared.dt == pytest.approx(5 * raw.dt)


@needs_data
def test_aliases_are_case_insensitive():
    star = D.load("star")
    for alias in ("2-D star1", "STAR1", "Star"):
        np.testing.assert_array_equal(D.load(alias).positions, star.positions)
    assert D.load("2-D star2", drop_approach=False).n_points == 848
    assert D.load("z").name == "Z_shape"
    assert D.load("rshape").name == "RShape"


@needs_data
@pytest.mark.parametrize("name", ROBOT)
def test_auto_approach_trimming(name):
    raw = D.load(name, drop_approach=None, subsample=1, xy_only=False)
    trimmed = D.load(name, subsample=1, xy_only=False)
    removed = raw.n_points - trimmed.n_points
    assert trimmed.meta["dropped_rows"] == removed
    assert 0 < removed < raw.n_points / 2
    np.testing.assert_array_equal(trimmed.positions, raw.positions[removed:])
    loops = trimmed.positions
    # the home pose (first raw point) is far from the loops ...
    assert _on_loop(np.vstack([raw.positions[:1], loops]), 1) > 0.2
    # ... while the first kept point lies on them (excluding its own neighbours)
    assert _on_loop(loops, window=trimmed.n_points // 20) < 0.05
    if name in ZJUT:  # the paper drops the first 500 rows of these files
        assert 250 <= removed <= 750


@needs_data
def test_drop_approach_options():
    raw = D.load("circle", drop_approach=None)
    assert raw.n_points == 999
    assert D.load("circle", drop_approach=False).n_points == 999
    assert D.load("circle", drop_approach=100).n_points == 899
    assert D.load("star2", drop_approach=False).n_points == 848
    removed = 848 - D.load("star2").n_points  # star2 starts with an approach too: trimmed by default
    assert 50 < removed < 424
    with pytest.raises(DemonstrationError, match="drop_approach"):
        D.load("circle", drop_approach="yes")
    with pytest.raises(DemonstrationError, match="subsample"):
        D.load("circle", subsample=0)


@needs_data
def test_zjut_default_subsample_is_5():
    full = D.load("J_shape", subsample=1)
    five = D.load("J_shape")
    assert five.n_points == math.ceil(full.n_points / 5)
    np.testing.assert_array_equal(five.positions, full.positions[::5])


def test_unknown_name_lists_available():
    with pytest.raises(DemonstrationError, match="unknown dataset 'nope'.*circle"):
        D.load("nope")


# --------------------------------------------------------------------------
# data folder lookup
# --------------------------------------------------------------------------


def test_missing_data_folder_message(tmp_path, monkeypatch):
    missing = tmp_path / "nowhere"
    with pytest.raises(DatasetNotFoundError, match="nowhere") as info:
        D.load("circle", data_dir=missing)
    assert "PERIODIC_DS_DATA" in str(info.value)
    assert isinstance(info.value, FileNotFoundError)

    monkeypatch.setenv("PERIODIC_DS_DATA", str(missing))
    with pytest.raises(DatasetNotFoundError, match="environment variable PERIODIC_DS_DATA"):
        D.data_dir()

    monkeypatch.delenv("PERIODIC_DS_DATA")
    fake = [tmp_path / "a" / "shared", tmp_path / "b" / "shared"]
    monkeypatch.setattr("periodic_ds.datasets._loaders._default_candidates", lambda: fake)
    with pytest.raises(DatasetNotFoundError) as info:
        D.available()
    msg = str(info.value)
    assert all(str(p) in msg for p in fake) and "data_dir=" in msg


def test_env_var_override(tmp_path, monkeypatch):
    pos, _, _ = _loop_demo()
    (tmp_path / "shapes2d").mkdir()
    np.savetxt(tmp_path / "shapes2d" / "RShape.txt", pos)
    monkeypatch.setenv("PERIODIC_DS_DATA", str(tmp_path))
    assert D.data_dir() == tmp_path.resolve()
    assert D.available() == ["RShape"]
    demo = D.load("RShape")
    np.testing.assert_allclose(demo.positions, pos)
    with pytest.raises(DatasetNotFoundError, match="circle"):
        D.load("circle")  # a registered name whose file is absent
    other = tmp_path / "other"
    other.mkdir()
    assert D.available(data_dir=other) == []  # explicit argument wins


# --------------------------------------------------------------------------
# Demonstration
# --------------------------------------------------------------------------


def test_demonstration_basics_and_immutability():
    pos, vel, t = _loop_demo()
    demo = Demonstration(pos, vel, dt=0.02, name="loop")
    assert (demo.n_points, demo.dim, len(demo)) == (300, 2, 300)
    assert demo.times[0] == 0 and demo.times[-1] == pytest.approx(299 * 0.02)
    np.testing.assert_allclose(demo.speed, np.linalg.norm(vel, axis=1))
    assert "loop" in repr(demo) and "n_points=300" in repr(demo)
    with pytest.raises(ValueError):
        demo.positions[0, 0] = 1.0
    pos[0, 0] = 99.0  # the demonstration holds a copy
    assert demo.positions[0, 0] != 99.0
    with pytest.raises(AttributeError):
        demo.dt = 1.0


def test_demonstration_transformations():
    pos, vel, _ = _loop_demo()
    demo = Demonstration(np.c_[pos, 0.1 * pos[:, 0]], np.c_[vel, 0.1 * vel[:, 0]])
    assert demo.dim == 3
    xy = demo.xy()
    np.testing.assert_array_equal(xy.positions, pos)
    assert demo.select([2]).dim == 1
    sub = demo.subsample(3)
    assert sub.n_points == 100 and sub.dt == pytest.approx(0.06)
    np.testing.assert_array_equal(sub.positions, demo.positions[::3])
    dropped = demo.drop(10)
    assert dropped.n_points == 290 and dropped.times[0] == pytest.approx(0.2)
    np.testing.assert_allclose(demo.scaled(2.0).velocities, 2 * demo.velocities)
    np.testing.assert_allclose(demo.shifted([1, 2, 3]).positions, demo.positions + [1, 2, 3])
    np.testing.assert_array_equal(demo.shifted(1.0).velocities, demo.velocities)
    with pytest.raises(DemonstrationError, match="out of range"):
        demo.select([5])
    with pytest.raises(DemonstrationError, match="fewer than 20"):
        demo.drop(290)


def test_finite_difference_velocities_with_times():
    t = np.cumsum(np.r_[0.0, np.random.default_rng(1).uniform(0.01, 0.02, 399)])
    pos = np.c_[np.sin(t), np.cos(2 * t)]
    demo = Demonstration(pos, times=t)
    assert demo.dt == pytest.approx(np.median(np.diff(t)))
    # second-order differences on a non-uniform grid: error ~ h^2
    np.testing.assert_allclose(demo.velocities, np.c_[np.cos(t), -2 * np.sin(2 * t)], atol=2e-3)


@pytest.mark.parametrize(
    ("kwargs", "pattern"),
    [
        ({"positions": np.zeros(50)}, "2-D array"),
        ({"positions": np.zeros((3, 50, 2))}, "2-D array"),
        ({"positions": np.random.default_rng(0).normal(size=(7, 2))}, "at least 20 points, got 7"),
        ({"positions": np.ones((30, 2))}, "constant"),
        ({"positions": "abc"}, "numeric"),
    ],
)
def test_bad_positions(kwargs, pattern):
    with pytest.raises(DemonstrationError, match=pattern):
        Demonstration(**kwargs)


def test_bad_values_name_the_row():
    pos, vel, t = _loop_demo()
    bad = pos.copy()
    bad[17, 1] = np.nan
    with pytest.raises(DemonstrationError, match="positions contain NaN values at row 17"):
        Demonstration(bad)
    badv = vel.copy()
    badv[5, 0] = np.inf
    with pytest.raises(DemonstrationError, match="velocities contain inf values at row 5"):
        Demonstration(pos, badv)
    with pytest.raises(DemonstrationError, match="same shape"):
        Demonstration(pos, vel[:, :1])
    with pytest.raises(DemonstrationError, match="all zero"):
        Demonstration(pos, np.zeros_like(pos))
    for dt in (0.0, -1.0, np.nan, np.inf):
        with pytest.raises(DemonstrationError, match="dt must be a positive finite"):
            Demonstration(pos, dt=dt)
    dup = t.copy()
    dup[40] = dup[39]
    with pytest.raises(DemonstrationError, match=r"duplicated timestamp at row 40"):
        Demonstration(pos, times=dup)
    back = t.copy()
    back[60] = back[58]
    with pytest.raises(DemonstrationError, match=r"time goes backwards at row 60"):
        Demonstration(pos, times=back)
    with pytest.raises(DemonstrationError, match="times must have shape"):
        Demonstration(pos, times=t[:-1])


# --------------------------------------------------------------------------
# periodicity and approach detection
# --------------------------------------------------------------------------


def _with_approach(start, loops):
    """Straight approach from ``start`` to loops[0] at the loops' speed, then the loops."""
    step = float(np.median(np.linalg.norm(np.diff(loops, axis=0), axis=1)))
    n = int(np.linalg.norm(loops[0] - start) / step)
    s = np.linspace(0.0, 1.0, n, endpoint=False)[:, None]
    return np.vstack([start + s * (loops[0] - start), loops]), n


def test_approach_detection_on_synthetic_curves():
    loops = D.synthetic("rose", n_loops=4, noise=0.002).positions
    pos, n_app = _with_approach(np.array([2.0, 1.5]), loops)
    demo = Demonstration(pos, name="approached")
    found = demo.approach_length()
    assert abs(found - n_app) <= 5
    assert demo.trim_approach().n_points == pos.shape[0] - found
    # no approach -> nothing removed
    assert D.approach_length(loops) <= 2
    assert D.estimate_period(loops) == 200


def test_approach_crossing_the_loop_is_not_taken_as_its_start():
    # the approach enters the ellipse on its left, crosses the inside and joins
    # the loop on the right side: the first loop point is the right one.
    loops = D.synthetic("ellipse", n_loops=4, noise=0.0).positions  # starts at (0.5, 0)
    pos, n_app = _with_approach(np.array([-1.5, 0.0]), loops)
    found = Demonstration(pos).approach_length()
    assert abs(found - n_app) <= 5


def test_not_periodic_raises():
    t = np.linspace(0, 1, 300)
    spiral = np.c_[t * np.cos(6 * t), t * np.sin(6 * t)]
    demo = Demonstration(spiral, name="spiral")
    assert D.estimate_period(spiral) is None
    assert not D.is_periodic(spiral)
    with pytest.raises(DemonstrationError, match="does not return to its start: not periodic"):
        demo.trim_approach()


def test_closure_error():
    loops = D.synthetic("ellipse", n_loops=2, noise=0.0).positions
    assert D.closure_error(loops) < 0.01 and D.is_periodic(loops)
    half = loops[:100]  # half an ellipse does not come back
    assert D.closure_error(half) > 0.4


# --------------------------------------------------------------------------
# synthetic
# --------------------------------------------------------------------------


@pytest.mark.parametrize("kind", D.SYNTHETIC_KINDS)
def test_synthetic_curves(kind):
    demo = D.synthetic(kind, n_loops=3, points_per_loop=200, noise=0.0, dt=0.02)
    assert demo.n_points == 600 and demo.dim == (3 if kind == "saddle" else 2)
    assert 0.99 < demo.extent.max() < 1.01  # size ~ 1
    assert np.ptp(demo.speed) < 1e-6 * demo.speed.mean()  # constant speed
    # the curve closes: one period later it is at the same point
    np.testing.assert_allclose(demo.positions[200:], demo.positions[:-200], atol=1e-6)
    # second-order finite differences agree with the analytic velocities:
    # relative error < 2 % (rounded-rectangle corners), < 1 % (the rose's dents), < 0.5 % for the others
    fd = Demonstration(demo.positions, dt=demo.dt).velocities
    rel = np.linalg.norm(fd - demo.velocities, axis=1) / demo.speed
    assert rel.max() < {"rectangle": 0.02, "rose": 0.01}.get(kind, 0.005)


def test_synthetic_noise_and_seed():
    clean = D.synthetic(noise=0.0)
    a = D.synthetic(noise=0.01, random_state=3)
    b = D.synthetic(noise=0.01, random_state=np.random.default_rng(3))
    np.testing.assert_array_equal(a.positions, b.positions)
    assert not np.array_equal(a.positions, D.synthetic(noise=0.01, random_state=4).positions)
    assert np.std(a.positions - clean.positions) == pytest.approx(0.01, rel=0.1)
    np.testing.assert_array_equal(a.velocities, clean.velocities)  # velocities noise-free
    assert a.name == "synthetic-rose"
    with pytest.raises(DemonstrationError, match="unknown synthetic kind"):
        D.synthetic("hexagon")


@pytest.mark.parametrize("kind", ["rose", "bean"])
def test_rose_and_bean_are_not_convex(kind):
    pos = D.synthetic(kind, n_loops=1, noise=0.0).positions
    d1 = np.gradient(pos, axis=0)
    d2 = np.gradient(d1, axis=0)
    curvature = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
    assert curvature.max() > 0 and curvature.min() < 0


def _radius_maxima(kind):
    """Strict local maxima, cyclically, of the distance to the centroid over one lap."""
    pos = D.synthetic(kind, n_loops=1, points_per_loop=400, noise=0.0).positions
    r = np.linalg.norm(pos - pos.mean(axis=0), axis=1)
    return int(np.sum((r > np.roll(r, 1)) & (r > np.roll(r, -1))))


def test_rose_has_three_petals_and_is_a_simple_star_shaped_loop():
    assert _radius_maxima("rose") == 3
    pos = D.synthetic("rose", n_loops=1, points_per_loop=400, noise=0.0).positions
    angle = np.unwrap(np.arctan2(*(pos - pos.mean(axis=0))[:, ::-1].T))
    assert np.all(np.diff(angle) > 0)  # one turn about the centre, angle always increasing: simple
    assert np.diff(angle).sum() == pytest.approx(2 * np.pi, rel=0.02)


def test_bean_has_two_unequal_lobes():
    assert _radius_maxima("bean") == 2


# --------------------------------------------------------------------------
# load_file
# --------------------------------------------------------------------------


def test_load_file_txt_with_time_column(tmp_path):
    pos, vel, t = _loop_demo()
    path = tmp_path / "demo.txt"
    np.savetxt(path, np.c_[t + 1.0, pos, vel], header="t x y vx vy", comments="")
    demo = D.load_file(path)
    np.testing.assert_allclose(demo.times, t + 1.0)
    np.testing.assert_allclose(demo.positions, pos)
    np.testing.assert_allclose(demo.velocities, vel)
    assert demo.dt == pytest.approx(0.02) and demo.name == "demo"
    # without header: 5 columns (odd) with an increasing first one -> time
    np.savetxt(path, np.c_[t, pos, vel])
    assert D.load_file(path).times[-1] == pytest.approx(t[-1])
    # explicit layout
    demo = D.load_file(path, columns={"time": 0, "position": [1, 2], "velocity": [3, 4]})
    np.testing.assert_allclose(demo.velocities, vel)
    demo = D.load_file(path, columns=[1, 2], dt=0.05, name="xy")
    assert demo.dim == 2 and demo.dt == 0.05 and demo.name == "xy"


def test_load_file_csv_and_positions_velocities(tmp_path):
    pos, vel, _ = _loop_demo()
    path = tmp_path / "demo.csv"
    np.savetxt(path, pos, delimiter=",")
    demo = D.load_file(path)
    np.testing.assert_allclose(demo.positions, pos)
    assert demo.dt == 0.02
    np.testing.assert_allclose(demo.velocities, vel, rtol=0, atol=0.02 * np.abs(vel).max())
    # x y vx vy (even number of columns, second half = derivative) -> velocities given
    np.savetxt(path, np.c_[pos, vel], delimiter=",")
    demo = D.load_file(path)
    assert demo.dim == 2
    np.testing.assert_allclose(demo.velocities, vel)


def test_load_file_npy(tmp_path):
    pos, vel, _ = _loop_demo()
    np.save(tmp_path / "one.npy", pos)
    assert D.load_file(tmp_path / "one.npy").positions.shape == (300, 2)
    np.save(tmp_path / "lead1.npy", pos[None])
    assert isinstance(D.load_file(tmp_path / "lead1.npy"), Demonstration)
    np.save(tmp_path / "three.npy", np.stack([pos, 2 * pos, 3 * pos]))
    demos = D.load_file(tmp_path / "three.npy")
    assert isinstance(demos, list) and len(demos) == 3
    np.testing.assert_allclose(demos[2].positions, 3 * pos)
    assert demos[1].name == "three[1]"
    np.save(tmp_path / "obj.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(DemonstrationError, match="pickle"):
        D.load_file(tmp_path / "obj.npy")
    np.save(tmp_path / "flat.npy", pos[:, 0])
    with pytest.raises(DemonstrationError, match=r"shape \(n, d\)"):
        D.load_file(tmp_path / "flat.npy")


def _npy_with_header(shape, payload=b"\0" * 160, descr="<f8"):
    """The bytes of a version-1.0 ``.npy`` whose header claims ``shape`` (whatever follows it)."""
    h = f"{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape}, }}"
    h += " " * ((64 - (10 + len(h) + 1) % 64) % 64) + "\n"
    return b"\x93NUMPY\x01\x00" + len(h).to_bytes(2, "little") + h.encode() + payload


@pytest.mark.parametrize("shape, words", [((10 ** 10, 2), "160000000000 bytes) but only 160 bytes"),
                                          ((10 ** 17, 2), "truncated or damaged"), ((-5, 2), "negative shape"),
                                          ("(2**70, 2)", "not a valid .npy")])
def test_an_npy_header_is_checked_before_anything_is_allocated(tmp_path, shape, words):
    """np.load would try to allocate 149 GiB for the first (MemoryError); the claim is checked against the file."""
    p = tmp_path / "huge.npy"
    p.write_bytes(_npy_with_header(shape))
    with pytest.raises(DemonstrationError, match=re.escape(words)):
        D.load_file(p, dt=0.01)


def test_load_file_npz(tmp_path, monkeypatch):
    pos, _, t = _loop_demo()
    np.savez(tmp_path / "one.npz", positions=pos)
    assert D.load_file(tmp_path / "one.npz", dt=0.01).positions.shape == (300, 2)
    np.savez_compressed(tmp_path / "three.npz", demos=np.stack([pos, 2 * pos, 3 * pos]))
    demos = D.load_file(tmp_path / "three.npz", dt=0.01)
    assert len(demos) == 3 and np.allclose(demos[2].positions, 3 * pos)
    np.savez(tmp_path / "cols.npz", t=t, x=pos[:, 0], y=pos[:, 1])  # columns named like a CSV header
    demo = D.load_file(tmp_path / "cols.npz")
    np.testing.assert_allclose(demo.positions, pos)
    np.testing.assert_allclose(demo.times, t)
    np.savez(tmp_path / "ragged.npz", x=pos[:, 0], y=pos[:-1, 1])
    with pytest.raises(DemonstrationError, match=r"1-D columns of one length.*x \(300,\), y \(299,\)"):
        D.load_file(tmp_path / "ragged.npz")
    np.savez(tmp_path / "obj.npz", a=np.array([{"a": 1}], dtype=object))
    with pytest.raises(DemonstrationError, match="pickle"):
        D.load_file(tmp_path / "obj.npz")
    monkeypatch.setattr("periodic_ds.datasets._binary.MAX_NPZ_BYTES", 2 ** 22)
    with zipfile.ZipFile(tmp_path / "bomb.npz", "w", zipfile.ZIP_DEFLATED) as zf:  # 16 MiB of zeros, 16 kB packed
        with zf.open("x.npy", "w") as fh:
            fh.write(_npy_with_header((2 ** 20, 2), payload=bytes(2 ** 24)))
    assert (tmp_path / "bomb.npz").stat().st_size < 2 ** 16
    opened = []
    monkeypatch.setattr(zipfile.ZipFile, "open", lambda *a, **k: opened.append(a) or 1 / 0)
    with pytest.raises(DemonstrationError, match="unpacks to 16777344 bytes"):
        D.load_file(tmp_path / "bomb.npz")
    assert not opened  # refused from the archive's directory, before unpacking anything


def test_load_file_errors(tmp_path):
    pos, _, t = _loop_demo()
    cases = {
        "empty.txt": ("", "empty"),
        "blank.txt": ("\n  \n# only a comment\n", "empty"),
        "one.txt": ("1.0 2.0\n", "single data line"),
        "header_only.txt": ("x y\n", "header line but no data"),
        "text.txt": ("x y\n1 2\n3 4\nfoo bar\n5 6\n", r"non-numeric value 'foo' on line 4"),
        "ragged.txt": ("1 2\n3 4\n5\n", "line 3 has 1 columns, expected 2"),
        "nan.txt": ("1 2\n3 4\nnan 6\n7 8\n", r"NaN \(missing\) value on line 3; pass nan='drop'"),
        "short.txt": ("1 2\n3 4\n5 7\n", "at least 20 points, got 3"),
    }
    for fname, (text, pattern) in cases.items():
        path = tmp_path / fname
        path.write_text(text)
        with pytest.raises(DemonstrationError, match=pattern):
            D.load_file(path)
    # time stamps: duplicated / non-monotone, reported with the row
    tt = t.copy()
    tt[12] = tt[11]
    np.savetxt(tmp_path / "dup.txt", np.c_[tt, pos], header="time x y", comments="")
    with pytest.raises(DemonstrationError, match="duplicated timestamp at row 12"):
        D.load_file(tmp_path / "dup.txt")
    tt = t.copy()
    tt[30] = tt[28]
    np.savetxt(tmp_path / "back.txt", np.c_[tt, pos])
    with pytest.raises(DemonstrationError, match="time goes backwards at row 30"):
        D.load_file(tmp_path / "back.txt")
    with pytest.raises(DatasetNotFoundError, match="missing.txt"):
        D.load_file(tmp_path / "missing.txt")
    np.savetxt(tmp_path / "ok.txt", pos)
    with pytest.raises(DemonstrationError, match="out of range"):
        D.load_file(tmp_path / "ok.txt", columns={"position": [0, 5]})
    with pytest.raises(DemonstrationError, match="unknown keys"):
        D.load_file(tmp_path / "ok.txt", columns={"pos": [0, 1]})


def test_load_spec_reads_files_synthetic_kinds_and_names(tmp_path):
    path = tmp_path / "loop.csv"
    pos = D.synthetic("ellipse", n_loops=2, points_per_loop=40).positions
    np.savetxt(path, pos, delimiter=",")
    (from_file,) = D.load_spec(str(path))
    np.testing.assert_allclose(from_file.positions, pos)
    (rose,) = D.load_spec("synthetic")
    np.testing.assert_array_equal(rose.positions, D.synthetic("rose").positions)
    (ellipse,) = D.load_spec("synthetic:ellipse")
    np.testing.assert_array_equal(ellipse.positions, D.synthetic("ellipse").positions)
    with pytest.raises(D.DemonstrationError, match="unknown dataset 'Qshape'"):
        D.load_spec("Qshape", data_dir=tmp_path)


@needs_data
def test_load_spec_gives_a_list_for_every_dataset():
    assert len(D.load_spec("IShape_3demos")) == 3
    (star2,) = D.load_spec("star2")
    assert star2.positions.shape[1] == 2


# ---------------------------------------------------------------- the period family


def _turns_of_circle(samples_per_turn, n_turns, radius=1.0):
    """``n_turns`` turns of a circle, ``samples_per_turn`` per turn, the last sample one step short of the start."""
    theta = 2 * np.pi * np.arange(samples_per_turn * n_turns) / samples_per_turn
    return np.column_stack([radius * np.cos(theta), radius * np.sin(theta)])


def test_demonstration_period_given_lap():
    # a lap of samples 90..180 at 0.05 s per sample lasts 90 * 0.05 = 4.5 s, whatever the positions
    x = _turns_of_circle(90, 3)
    assert D.demonstration_period([x], 0.05, lap=(90, 180)) == (pytest.approx(4.5), True)
    assert D.demonstration_period([x[90:180]], 0.05, lap=(90, 180)) == (pytest.approx(4.5), True)


def test_demonstration_period_measured_repeat():
    # three turns of 80 samples at 0.025 s: a period of 80 * 0.025 = 2 s
    x = _turns_of_circle(80, 3, radius=2.0)
    assert D.demonstration_period([x], 0.025) == (pytest.approx(2.0), True)
    # only the first demonstration counts; a single array is taken as one demonstration
    assert D.demonstration_period([x, _turns_of_circle(50, 3)], 0.025) == (pytest.approx(2.0), True)
    assert D.demonstration_period(x, 0.025) == (pytest.approx(2.0), True)
    assert D.demonstration_period(Demonstration(x, dt=0.025), 0.025) == (pytest.approx(2.0), True)


def test_demonstration_period_from_path_length_of_one_turn():
    # One turn of 100 samples (too short to find a repeat in): 99 equal steps of
    # length s at the speed s / dt take 99 dt = 0.99 s, and the curve winds once.
    x = _turns_of_circle(100, 1)
    assert D.estimate_period(x) is None
    assert D.demonstration_period([x], 0.01) == (pytest.approx(0.99), False)


def test_demonstration_period_counts_turns_in_the_given_plane():
    # A helix along x: two turns of 50 samples in the (y, z) plane, one unit along x per sample.
    # Every step has the same length, so the path takes 99 dt = 1.98 s; it winds twice
    # around the (y, z) centre, so one turn lasts 1.98 / 2 = 0.99 s.
    k = np.arange(100)
    theta = 2 * np.pi * k / 50
    x = np.column_stack([k.astype(float), np.cos(theta), np.sin(theta)])
    assert D.estimate_period(x) is None  # the drift along x hides the repeat
    assert D.demonstration_period([x], 0.02, plane=x[:, 1:]) == (pytest.approx(0.99), False)


@pytest.mark.parametrize("kwargs, pattern", [
    ({"lap": (10, 10)}, "stop > start"),
    ({"lap": (1, 2, 3)}, "pair"),
    ({"plane": np.zeros((5, 2))}, "plane must have shape"),
])
def test_demonstration_period_bad_arguments(kwargs, pattern):
    with pytest.raises(DemonstrationError, match=pattern):
        D.demonstration_period([_turns_of_circle(100, 1)], 0.01, **kwargs)
    with pytest.raises(DemonstrationError, match="dt must be"):
        D.demonstration_period([_turns_of_circle(100, 1)], 0.0)
    with pytest.raises(DemonstrationError, match="at least one"):
        D.demonstration_period([], 0.01)


def test_estimate_period_seconds_is_the_sample_period_times_dt():
    x = _turns_of_circle(80, 3)
    demo = Demonstration(x, dt=0.025)
    assert D.estimate_period_seconds(x, 0.025) == pytest.approx(80 * 0.025, abs=1e-9)
    assert D.estimate_period_seconds(demo) == pytest.approx(2.0, abs=1e-9)  # dt of the Demonstration
    assert math.isnan(D.estimate_period_seconds(_turns_of_circle(100, 1), 0.01))
    with pytest.raises(DemonstrationError, match="dt is required"):
        D.estimate_period_seconds(x)


# --------------------------------------------------------------------------
# files read right, or refused with the fix named (issue 15)
# --------------------------------------------------------------------------


def _ellipse(n=400, dt=0.01, period=1.5):
    """Times (n,), positions (n, 2) in metres of an ellipse 0.1 m x 0.06 m and its analytic velocities."""
    t = np.arange(n) * dt
    w = 2 * np.pi / period
    pos = np.c_[0.05 * np.cos(w * t), 0.03 * np.sin(w * t)]
    vel = np.c_[-0.05 * w * np.sin(w * t), 0.03 * w * np.cos(w * t)]
    return t, pos, vel


def test_headerless_t_x_y_z_csv_takes_its_time_column_from_the_values(tmp_path):
    t, pos, _ = _ellipse()
    path = tmp_path / "txyz.csv"
    np.savetxt(path, np.c_[t + 3.0, pos, np.full(len(t), 0.3)], delimiter=",")  # t, x, y, z: four columns
    demo = D.load_file(path)
    assert demo.dim == 3 and demo.dt == pytest.approx(0.01)
    np.testing.assert_allclose(demo.times, t + 3.0)
    # uneven stamps (+-10 % jitter) are still time; a time column last is found too
    rng = np.random.default_rng(0)
    jittered = 3.0 + np.cumsum(0.01 * (1 + rng.uniform(-0.1, 0.1, len(t))))
    np.savetxt(path, np.c_[pos, jittered], delimiter=",")
    demo = D.load_file(path)
    assert demo.dim == 2 and demo.dt == pytest.approx(0.01, rel=0.05)
    # a loop's coordinates are never taken for time: three position columns stay three
    np.savetxt(path, np.c_[pos, pos[:, 0] * pos[:, 1]], delimiter=",")
    with pytest.warns(D.DefaultDtWarning, match="dt"):
        assert D.load_file(path).dim == 3


def test_load_file_dt_warns_when_assumed_and_is_used_when_given(tmp_path):
    t, pos, vel = _ellipse()
    path = tmp_path / "xy100.txt"
    np.savetxt(path, pos)
    with pytest.warns(D.DefaultDtWarning, match=r"assumed dt = 0.02 s.*load_file\(path, dt=<seconds>\).*--dt"):
        slow = D.load_file(path)
    assert D.estimate_period_seconds(slow.positions, slow.dt) == pytest.approx(3.0, rel=0.01)  # twice the truth
    with warnings.catch_warnings():
        warnings.simplefilter("error", D.DefaultDtWarning)
        demo = D.load_file(path, dt=0.01)
    assert D.estimate_period_seconds(demo.positions, demo.dt) == pytest.approx(1.5, rel=0.01)
    np.testing.assert_allclose(demo.velocities, vel, atol=0.01 * np.abs(vel).max())


def test_load_file_columns_and_time_column_by_name_or_index(tmp_path):
    t, pos, _ = _ellipse()
    path = tmp_path / "named.csv"
    np.savetxt(path, np.c_[pos[:, 1], t, pos[:, 0], np.zeros(len(t))], delimiter=",", header="y,time,x,extra",
               comments="")
    demo = D.load_file(path, columns=["x", "y"], time_column="time")
    np.testing.assert_allclose(demo.positions, pos)
    np.testing.assert_allclose(demo.times, t)
    same = D.load_file(path, columns=[2, 0], time_column=1)
    np.testing.assert_array_equal(same.positions, demo.positions)
    mapped = D.load_file(path, columns={"time": "TIME", "position": ["x", "y"]})
    np.testing.assert_array_equal(mapped.times, demo.times)
    with pytest.raises(DemonstrationError, match="no column named 'z'; the header names y, time, x, extra"):
        D.load_file(path, columns=["x", "z"], time_column="time")
    with pytest.raises(DemonstrationError, match="also one of the position columns"):
        D.load_file(path, columns=["x", "time"], time_column="time")
    bare = tmp_path / "bare.txt"
    np.savetxt(bare, pos)
    with pytest.raises(DemonstrationError, match="no header line; give column indices"):
        D.load_file(bare, columns=["x", "y"], dt=0.01)


def test_load_file_dt_that_contradicts_the_time_stamps_is_refused(tmp_path):
    t, pos, _ = _ellipse()
    path = tmp_path / "txy.txt"
    np.savetxt(path, np.c_[t, pos])
    with pytest.raises(DemonstrationError, match=r"median step 0.01 s\) but dt=0.02.*time_column=None"):
        D.load_file(path, dt=0.02)
    assert D.load_file(path, dt=0.01).dt == 0.01
    ignored = D.load_file(path, dt=0.02, time_column=None)
    assert ignored.dim == 3 and ignored.dt == 0.02


def test_load_file_units_scale_to_metres_and_are_recorded(tmp_path):
    t, pos, vel = _ellipse()
    path = tmp_path / "mm.txt"
    np.savetxt(path, np.c_[t, 1000 * pos, 1000 * vel])  # t x y vx vy, millimetres
    demo = D.load_file(path, units="mm")
    np.testing.assert_allclose(demo.positions, pos)
    np.testing.assert_allclose(demo.velocities, vel)
    assert demo.meta["units"] == "m" and demo.meta["file_units"] == "mm"
    assert "units" not in D.load_file(path).meta
    with pytest.raises(DemonstrationError, match="units must be one of 'm', 'cm', 'mm'.*got 'inch'"):
        D.load_file(path, units="inch")


def test_raw_arrays_without_dt_warn_with_the_fix():
    _, pos, _ = _ellipse()
    with pytest.warns(D.DefaultDtWarning, match=r"assumed dt = 0.02 s.*Demonstration\(positions, dt=<seconds>\)"):
        demo = Demonstration(pos)
    assert demo.dt == 0.02
    with warnings.catch_warnings():
        warnings.simplefilter("error", D.DefaultDtWarning)
        Demonstration(pos, dt=0.01)
        Demonstration(pos, times=np.arange(len(pos)) * 0.01)
        D.as_demonstrations(Demonstration(pos, dt=0.01), "PeriodicDS")
    with pytest.warns(D.DefaultDtWarning, match=r"PeriodicDS.fit got a raw array.*Demonstration\(X, dt=<seconds>\)"):
        (demo,) = D.as_demonstrations(pos, "PeriodicDS")
    assert demo.dt == 0.02


def test_fit_refuses_targets_y():
    from periodic_ds import PeriodicDS

    _, pos, vel = _ellipse()
    with pytest.raises(ValueError, match="y must be None"):
        PeriodicDS(epochs=1).fit(Demonstration(pos, dt=0.01), vel)


@pytest.mark.parametrize("shape", [(2, 500), (3, 200)])
def test_transposed_arrays_get_a_hint(shape):
    X = np.random.default_rng(0).normal(size=shape)
    with pytest.raises(DemonstrationError, match=rf"at least 20 points, got {shape[0]} .*transposed.*pass X\.T"):
        Demonstration(X, dt=0.01)


def test_too_few_points_without_a_transposed_look_has_no_hint():
    with pytest.raises(DemonstrationError) as info:
        Demonstration(np.random.default_rng(0).normal(size=(5, 2)), dt=0.01)
    assert "transposed" not in str(info.value)


def test_transposed_npy_file_gets_the_hint(tmp_path):
    _, pos, _ = _ellipse()
    np.save(tmp_path / "dmp.npy", pos.T)
    with pytest.raises(DemonstrationError, match=r"dmp.npy: .*pass X\.T"):
        D.load_file(tmp_path / "dmp.npy", dt=0.01)


@pytest.mark.parametrize("sep, comma_line", [(";", "0,5;1,25"), ("\t", "0,5\t1,25"), (" ", "0,5 1,25")],
                         ids=["semicolon", "tab", "space"])
def test_decimal_commas_are_read(tmp_path, sep, comma_line):
    _, pos, _ = _ellipse(n=60)
    lines = [comma_line] + [sep.join(f"{v:.6f}".replace(".", ",") for v in row) for row in pos]
    path = tmp_path / "comma.csv"
    path.write_text("x;y\n".replace(";", sep) * (sep != " ") + "\n".join(lines) + "\n")
    demo = D.load_file(path, dt=0.01)
    np.testing.assert_allclose(demo.positions[0], [0.5, 1.25])
    np.testing.assert_allclose(demo.positions[1:], pos, atol=1e-6)


def test_mixed_separators_are_named(tmp_path):
    path = tmp_path / "mixed.csv"
    path.write_text("".join(f"{i},5 {i},25,{i}\n" for i in range(30)))
    with pytest.raises(DemonstrationError, match="non-numeric value.*mix separators.*';' or tabs"):
        D.load_file(path, dt=0.01)


def test_a_mistyped_path_is_a_missing_file_with_near_names(tmp_path):
    _, pos, _ = _ellipse()
    np.savetxt(tmp_path / "loop.csv", pos, delimiter=",")
    with pytest.raises(DatasetNotFoundError, match=r"no such file: .*lop\.csv \(did you mean .*loop\.csv"):
        D.load_file(tmp_path / "lop.csv")
    with pytest.raises(DatasetNotFoundError, match=r"no such file: .*missing\.csv"):
        D.load_spec(str(tmp_path / "missing.csv"))
    with pytest.raises(DatasetNotFoundError, match=r"no such file: missing\.csv"):
        D.load_spec("missing.csv")


def test_a_bare_name_that_is_neither_says_both():
    with pytest.raises(DemonstrationError, match=r"'nosuchthing' is neither a file \(no such file: .*\) nor a bundled "
                                                 r"dataset \(unknown dataset 'nosuchthing'; available: RShape"):
        D.load_spec("nosuchthing")


@needs_data
def test_a_dataset_name_with_a_suffix_and_file_options_on_a_dataset_are_named():
    with pytest.raises(DatasetNotFoundError, match=r"no such file: circle\.txt; 'circle' \(without the suffix\)"):
        D.load_spec("circle.txt")
    with pytest.raises(DemonstrationError, match=r"dt= \(--dt\) apply only to demonstration files"):
        D.load_spec("circle", dt=0.01)


def _with_nan(pos, rows):
    bad = pos.copy()
    bad[rows, 0] = np.nan
    return bad


def test_nan_rows_are_refused_with_the_rows_and_the_option():
    _, pos, _ = _ellipse()
    with pytest.raises(DemonstrationError, match=r"NaN values at rows 10, 11, 200 \(3 in total\); pass nan='drop'.*"
                                                 r"nan='interpolate'"):
        Demonstration(_with_nan(pos, [10, 11, 200]), dt=0.01)


def test_nan_drop_keeps_the_gap_in_time():
    t, pos, _ = _ellipse()
    demo = Demonstration(_with_nan(pos, [10, 11, 200]), dt=0.01, nan="drop")
    keep = np.setdiff1d(np.arange(len(t)), [10, 11, 200])
    np.testing.assert_allclose(demo.positions, pos[keep])
    np.testing.assert_allclose(demo.times, t[keep])
    assert demo.dt == 0.01 and demo.meta["nan_rows"] == [10, 11, 200]


def test_nan_interpolate_fills_in_time():
    t, pos, _ = _ellipse()
    demo = Demonstration(_with_nan(pos, [10, 11, 12, 200]), dt=0.01, nan="interpolate")
    assert demo.n_points == len(t)
    np.testing.assert_allclose(demo.positions, pos, atol=1e-5)  # a cubic spline through a smooth curve
    np.testing.assert_allclose(demo.times, t)
    edge = Demonstration(_with_nan(pos, [0, 1, 399]), dt=0.01, nan="interpolate")  # nothing to interpolate between
    np.testing.assert_allclose(edge.times, t[2:399])


def test_inf_is_never_taken_for_a_missing_value():
    _, pos, _ = _ellipse()
    bad = pos.copy()
    bad[7, 1] = np.inf
    for mode in ("raise", "drop", "interpolate"):
        with pytest.raises(DemonstrationError, match="inf values at row 7: inf is not a missing value"):
            Demonstration(bad, dt=0.01, nan=mode)
    with pytest.raises(DemonstrationError, match="nan must be one of 'raise', 'drop', 'interpolate'"):
        Demonstration(pos, dt=0.01, nan="skip")


def test_load_file_nan_names_the_lines_and_drops_or_interpolates(tmp_path):
    t, pos, _ = _ellipse()
    path = tmp_path / "gaps.csv"
    rows = [",".join(f"{v:.9f}" for v in r) for r in np.c_[t, pos]]
    rows[5] = f"{t[5]:.9f},nan,{pos[5, 1]:.9f}"
    rows[6] = f"{t[6]:.9f},,{pos[6, 1]:.9f}"  # an empty field is a missing value
    path.write_text("t,x,y\n" + "\n".join(rows) + "\n")
    with pytest.raises(DemonstrationError, match=r"NaN \(missing\) value on lines 7, 8 \(2 in total\); pass "
                                                 r"nan='drop'.*--nan drop"):
        D.load_file(path)
    dropped = D.load_file(path, nan="drop")
    assert dropped.n_points == len(t) - 2 and dropped.meta["nan_rows"] == [5, 6]
    filled = D.load_file(path, nan="interpolate")
    np.testing.assert_allclose(filled.positions, pos, atol=1e-6)


def test_savgol_velocity_is_exact_on_a_cubic_and_survives_noise():
    t = np.arange(200) * 0.01
    cubic = np.c_[t ** 3 - t, 2 * t ** 2 + t]  # a cubic fit reproduces a cubic: its derivative is exact
    demo = Demonstration(cubic, dt=0.01, velocity="savgol", window=11)
    np.testing.assert_allclose(demo.velocities, np.c_[3 * t ** 2 - 1, 4 * t + 1], atol=1e-9)
    assert demo.meta["velocity"] == "savgol" and demo.meta["window"] == 11
    # uneven time stamps: the chain rule keeps it right
    tu = np.cumsum(0.01 * (1 + 0.05 * np.sin(np.arange(200))))
    uneven = Demonstration(np.c_[tu ** 3, tu ** 2], times=tu, velocity="savgol", window=9)
    np.testing.assert_allclose(uneven.velocities[5:-5], np.c_[3 * tu ** 2, 2 * tu][5:-5], rtol=0.02, atol=1e-3)
    # +-0.5 mm jitter on a 0.1 m loop at 100 Hz: the peak speed stays near the true one
    tt, pos, vel = _ellipse(n=600)
    noisy = pos + np.random.default_rng(0).uniform(-5e-4, 5e-4, pos.shape)
    true_peak = np.linalg.norm(vel, axis=1).max()
    fd = Demonstration(noisy, dt=0.01).speed.max()
    sg = Demonstration(noisy, dt=0.01, velocity="savgol").speed.max()
    assert abs(sg / true_peak - 1) < 0.1 < fd / true_peak - 1


def test_bound_speeds_are_robust_where_estimated_and_given_velocities_are_kept():
    # the same +-0.5 mm jitter: finite-difference velocities, but the bound's speeds are Savitzky-Golay's
    tt, pos, vel = _ellipse(n=600)
    noisy = pos + np.random.default_rng(1).uniform(-5e-4, 5e-4, pos.shape)
    true_peak = np.linalg.norm(vel, axis=1).max()
    fd = Demonstration(noisy, dt=0.01)
    assert fd.meta["velocity"] == "gradient" and fd.speed.max() / true_peak - 1 > 0.1
    np.testing.assert_array_equal(D.bound_speeds(fd), Demonstration(noisy, dt=0.01, velocity="savgol").speed)
    assert abs(D.bound_speeds(fd).max() / true_peak - 1) < 0.1
    # derived demonstrations keep the provenance, so the rule follows them
    assert D.bound_speeds(fd.with_name("x")).max() == D.bound_speeds(fd).max()
    # velocities given by the caller are the caller's statement of the speed: used as they are
    given = Demonstration(noisy, 3 * vel, dt=0.01)
    assert "velocity" not in given.meta
    np.testing.assert_array_equal(D.bound_speeds(given), np.linalg.norm(3 * vel, axis=1))


@pytest.mark.filterwarnings("ignore:the learned model fails the quick verify checks")  # 20 epochs: only the bound
def test_fit_speed_bound_comes_from_bound_speeds(rose):
    from periodic_ds import PeriodicDS

    noisy = Demonstration(rose.positions + np.random.default_rng(2).uniform(-0.01, 0.01, rose.positions.shape),
                          dt=rose.dt)
    m = PeriodicDS(epochs=20, n_init=1, gp_max_points=60, random_state=0, tangential="speed").fit(noisy)
    assert m.max_speed_ == pytest.approx(2.0 * D.bound_speeds(noisy).max(), rel=1e-12)
    assert m.max_speed_ < 2.0 * noisy.speed.max()  # the jitter's finite differences would have set it higher


def test_savgol_options_are_checked():
    _, pos, vel = _ellipse()
    for dt, window in [(0.02, 9), (0.01, 15), (0.001, 151), (0.1, 7)]:  # odd, spanning 0.15 s, at least 7 samples
        assert Demonstration(pos, dt=dt, velocity="savgol").meta["window"] == window
    with pytest.raises(DemonstrationError, match="window must be an odd number of samples"):
        Demonstration(pos, dt=0.01, velocity="savgol", window=10)
    with pytest.raises(DemonstrationError, match="velocity must be one of 'gradient', 'savgol'"):
        Demonstration(pos, dt=0.01, velocity="spline")
    with pytest.raises(DemonstrationError, match="window applies to velocity='savgol' only"):
        Demonstration(pos, dt=0.01, window=11)
    with pytest.raises(DemonstrationError, match="velocities were given"):
        Demonstration(pos, vel, dt=0.01, velocity="savgol")


def test_load_file_velocity_option_replaces_the_velocity_columns(tmp_path):
    t, pos, vel = _ellipse()
    path = tmp_path / "xyv.txt"
    np.savetxt(path, np.c_[t, pos, 3 * vel])  # velocity columns that are off by a factor of 3
    assert np.allclose(D.load_file(path).velocities, 3 * vel)
    demo = D.load_file(path, velocity="savgol")
    np.testing.assert_allclose(demo.velocities, vel, atol=0.01 * np.abs(vel).max())


def _approach_case():
    """An approach of 100 samples from a home pose 0.19 m away that crosses a loop drawn 3 times (186 per lap)."""
    loops = D.synthetic("rose", n_loops=3, points_per_loop=186).positions * 0.1 + np.array([0.5, 0.0])
    home = loops[0] + 0.19 * np.array([np.cos(2.95), np.sin(2.95)])
    s = np.linspace(0.0, 1.0, 100, endpoint=False)[:, None]
    pos = np.vstack([home + s * (loops[0] - home), loops])
    return pos + np.random.default_rng(0).normal(0, 3e-4, pos.shape), loops


def test_trim_approach_removes_an_approach_that_crosses_the_loop():
    pos, loops = _approach_case()
    diag = _diag(loops)
    crossing = np.flatnonzero(np.linalg.norm(pos[:100, None] - loops[None, ::4], axis=2).min(axis=1) < 0.03 * diag)
    assert crossing.size and crossing[0] < 80  # the approach passes over the loop well before it joins it
    demo = Demonstration(pos, dt=0.01, name="approached")
    trimmed = demo.trim_approach()
    removed = demo.n_points - trimmed.n_points
    assert 90 <= removed <= 105
    D.check_loop(trimmed)  # what is left is one simple loop, drawn three times


def test_a_row_index_column_is_neither_time_nor_a_coordinate(tmp_path):
    _, pos, _ = _ellipse()
    path = tmp_path / "pandas.csv"
    np.savetxt(path, np.c_[np.arange(len(pos)), pos], delimiter=",", fmt=["%d", "%.12e", "%.12e"])
    with pytest.warns(D.DefaultDtWarning, match="column 0 counts the samples"):
        demo = D.load_file(path)
    np.testing.assert_allclose(demo.positions, pos, atol=1e-12)
    assert demo.dt == 0.02 and demo.meta["index_column"] == 0
    assert D.load_file(path, dt=0.01).dt == 0.01
