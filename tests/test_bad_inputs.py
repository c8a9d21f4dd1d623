"""Every bad input of docs/bad_inputs.md: its error type and a key phrase of its message.

Cases the library does not reject yet (a figure eight, a straight line, a
stroke that does not close, an edited header byte) are tested through the
proposed checks (:func:`periodic_ds.datasets._checks.check_loop`, the
``direction`` check of :func:`periodic_ds.verify.verify`) and, where the
wiring is pending, as non-strict expected failures.
"""

import json
import os
import struct
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from periodic_ds import Demonstration, DemonstrationError, ModelFileError, PeriodicDS, PeriodicSystem, datasets
from periodic_ds.datasets._checks import check_loop, loop_problems, self_intersections

T = np.arange(60) * 0.02
CIRCLE = np.column_stack([np.cos(T * 3), np.sin(T * 3)])
TT = np.arange(600) * 0.02
W = 2 * np.pi / 4.0
FIGURE_EIGHT = np.c_[np.sin(W * TT), np.sin(W * TT) * np.cos(W * TT)]
LINE = np.c_[TT, 2 * TT]
BACK_AND_FORTH = np.c_[np.sin(W * TT), 2 * np.sin(W * TT)]
OPEN_STROKE = np.c_[np.cos(W * TT / 6), np.sin(W * TT / 6)]


@pytest.fixture(scope="module")
def model_file(tmp_path_factory):
    rose = datasets.synthetic("rose", n_loops=2, points_per_loop=100)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = PeriodicDS(epochs=20, n_init=1, random_state=0, gp_max_points=60).fit(rose)
    path = model.save(tmp_path_factory.mktemp("model") / "good.safetensors")
    return model, path, path.read_bytes()


# ---------------------------------------------------------------- data files and arrays
@pytest.mark.parametrize("text, phrase", [
    ("", "file is empty"),
    ("1 2\n", "single data line"),
    ("1 2\n3 four\n" * 20, "non-numeric value 'four' on line 2"),
    ("".join(f"{x} {y}\n" for x, y in np.vstack([CIRCLE[:30], [np.nan, 0], CIRCLE[31:]])),
     r"NaN \(missing\) value on line 31; pass nan="),
], ids=["empty file", "one line", "non-numeric text", "NaN row in a file"])
def test_bad_files(tmp_path, text, phrase):
    p = tmp_path / "demo.txt"
    p.write_text(text)
    with pytest.raises(DemonstrationError, match=phrase):
        datasets.load_file(p)


@pytest.mark.parametrize("make, phrase", [
    (lambda: Demonstration(np.vstack([CIRCLE[:30], [np.nan, 0], CIRCLE[31:]])), "NaN values at row 30"),
    (lambda: Demonstration(np.vstack([CIRCLE[:30], [np.inf, 0], CIRCLE[31:]])), "inf values at row 30"),
    (lambda: Demonstration(CIRCLE, times=np.r_[T[:10], T[9], T[11:]]), "duplicated timestamp at row 10"),
    (lambda: Demonstration(CIRCLE, times=np.r_[T[:10], T[12], T[11], T[10], T[13:]]), "time goes backwards"),
    (lambda: Demonstration(CIRCLE[:7]), "at least 20 points"),
    (lambda: Demonstration(np.zeros(50)), "2-D array"),
    (lambda: Demonstration(np.ones((50, 2))), "all points identical"),
    (lambda: Demonstration(CIRCLE, velocities=np.zeros_like(CIRCLE)), "velocities are all zero"),
    (lambda: Demonstration(np.c_[T, T ** 2]).trim_approach(), "not periodic"),
    (lambda: datasets.load("Qshape"), "unknown dataset 'Qshape'"),
], ids=["NaN row", "inf row", "duplicated timestamps", "non-monotone time", "fewer than 20 points",
        "wrong shape", "single point repeated", "all-zero velocity", "not periodic", "unknown dataset"])
def test_bad_arrays(make, phrase):
    with pytest.raises(DemonstrationError, match=phrase):
        make()


def test_missing_data_folder(tmp_path):
    with pytest.raises(datasets.DatasetNotFoundError, match="data folder not found"):
        datasets.data_dir(tmp_path / "nowhere")


def test_mixed_dimensions():
    rose = datasets.synthetic("rose", n_loops=1, points_per_loop=50)
    with pytest.raises(DemonstrationError, match="mixed dimensions"):
        PeriodicDS(epochs=2).fit([rose, Demonstration(np.c_[CIRCLE, CIRCLE[:, :1]])])


# ---------------------------------------------------------------- not a simple closed loop
@pytest.mark.parametrize("positions, phrase", [
    (FIGURE_EIGHT, "crosses itself"),
    (FIGURE_EIGHT + np.random.default_rng(0).normal(scale=0.005, size=FIGURE_EIGHT.shape), "crosses itself"),
    (LINE, "straight line"),
    (BACK_AND_FORTH, "straight line"),
    (OPEN_STROKE, "does not close into a loop"),
], ids=["figure eight", "noisy figure eight", "straight line", "back and forth", "open stroke"])
def test_check_loop_rejects_non_loops(positions, phrase):
    with pytest.raises(DemonstrationError, match=phrase):
        check_loop(Demonstration(positions, name="bad"))
    assert any(phrase in p for p in loop_problems(positions))


@pytest.mark.parametrize("kind", ["rose", "ellipse", "rectangle", "saddle"])
def test_check_loop_accepts_loops(kind):
    check_loop(datasets.synthetic(kind))
    check_loop(datasets.synthetic(kind, n_loops=1))


def test_check_loop_accepts_the_bundled_datasets():
    try:
        datasets.data_dir()
    except FileNotFoundError:
        pytest.skip("no data folder")
    for name in ["RShape", "SShape", "OShape", "IShape", "circle", "rectangle", "star", "star2", "unregular",
                 "Z_shape", "J_shape"]:
        assert loop_problems(datasets.load(name)) == [], name


def test_self_intersections_geometry():
    sq = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    assert len(self_intersections(sq)) == 0
    bow = np.array([[0, 0], [1, 1], [1, 0], [0, 1]], float)  # a bow tie: one crossing at the middle
    np.testing.assert_allclose(self_intersections(bow), [[0.5, 0.5]])


def test_million_points_are_accepted_and_checked_quickly():
    big = datasets.synthetic("rose", n_loops=5000, points_per_loop=200, noise=0.003)
    assert big.n_points == 10**6
    check_loop(big)  # subsampled: well under a second


def test_fit_rejects_a_figure_eight():
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            PeriodicDS(epochs=2, n_init=1, gp_max_points=40).fit(Demonstration(FIGURE_EIGHT))
    except DemonstrationError as exc:
        assert "crosses itself" in str(exc)
    else:
        raise AssertionError("figure eight fitted silently")


# ---------------------------------------------------------------- states
def test_non_finite_states(model_file):
    model, _, _ = model_file
    with pytest.raises(ValueError, match="NaN or infinite"):
        model.velocity([[np.nan, 0.0]])
    with pytest.raises(ValueError, match="x0 contains NaN or infinite"):
        model.rollout([[np.inf, 0.0]], t_max=1.0)


# ---------------------------------------------------------------- model files
def _header(data):
    n = struct.unpack("<Q", data[:8])[0]
    return 8 + n


def test_truncated_model_file(model_file, tmp_path):
    _, _, good = model_file
    p = tmp_path / "trunc.safetensors"
    p.write_bytes(good[: len(good) // 2])
    with pytest.raises(ModelFileError, match="truncated or corrupt"):
        PeriodicDS.load(p)


def test_one_byte_of_the_weights_changed(model_file, tmp_path):
    _, _, good = model_file
    bad = bytearray(good)
    bad[_header(good) + 100] ^= 0x01
    p = tmp_path / "edit.safetensors"
    p.write_bytes(bytes(bad))
    with pytest.raises(ModelFileError, match="checksum"):
        PeriodicDS.load(p)


def test_one_byte_of_the_header_changed(model_file, tmp_path):
    _, _, good = model_file
    k = good.find(b'max_speed\\": ') + len(b'max_speed\\": ')
    bad = bytearray(good)
    bad[k] = ord("9") if bad[k] != ord("9") else ord("8")
    p = tmp_path / "edit_header.safetensors"
    p.write_bytes(bytes(bad))
    try:
        PeriodicDS.load(p)
    except ModelFileError:
        return
    raise AssertionError("a changed header byte loaded silently")


def _rewrite_header(src, dst, **changes):
    from safetensors import safe_open
    from safetensors.numpy import load_file, save_file

    with safe_open(str(src), framework="np") as fh:
        meta = json.loads(fh.metadata()["header"])
    meta.update(changes)
    save_file(load_file(str(src)), str(dst), metadata={"header": json.dumps(meta, sort_keys=True)})
    return dst


def test_newer_format_version(model_file, tmp_path):
    _, path, _ = model_file
    from periodic_ds import __version__
    from periodic_ds.io import FORMAT_VERSION

    p = _rewrite_header(path, tmp_path / "newer.safetensors", format_version=FORMAT_VERSION + 1,
                        library_version="99.0.0")
    with pytest.raises(ModelFileError, match="newer than this library") as info:
        PeriodicDS.load(p)
    assert "periodic-ds 99.0.0" in str(info.value) and f"periodic-ds {__version__}" in str(info.value)
    assert "pip install -U periodic-ds" in str(info.value)


@pytest.mark.parametrize("written, refused", [("99.0.0", True), ("0.1.1", True), ("0.10", True),
                                              ("0.1.0", False), ("0.0.9", False), ("0.1.0rc1", False)])
def test_a_newer_library_version_is_refused_naming_both(model_file, tmp_path, written, refused):
    """Same format version, newer library: refused (it may record constants this release would ignore)."""
    from periodic_ds import __version__
    from periodic_ds.io import load_arrays, save_arrays

    assert __version__ == "0.1.0"  # the cases above are written against it
    _, path, _ = model_file
    arrays, header = load_arrays(path)
    header = {k: v for k, v in header.items() if k not in ("format", "format_version", "sha256")}
    p = save_arrays(tmp_path / "other_lib.safetensors", arrays, dict(header, library_version=written))
    if not refused:
        PeriodicDS.load(p)
        return
    for load in (PeriodicDS.load, PeriodicSystem.load):
        with pytest.raises(ModelFileError) as info:
            load(p)
        assert f"written by periodic-ds {written} " in str(info.value)
        assert f"this library: periodic-ds {__version__}" in str(info.value)


@pytest.mark.parametrize("value", [0, -1, "2", 2.0, None, True])
def test_a_format_version_of_the_wrong_kind_is_refused(model_file, tmp_path, value):
    _, path, _ = model_file
    p = _rewrite_header(path, tmp_path / "odd.safetensors", format_version=value)
    with pytest.raises(ModelFileError, match="unknown model format version"):
        PeriodicDS.load(p)


def test_not_a_model_and_missing(tmp_path):
    p = tmp_path / "junk.safetensors"
    p.write_text("hello")
    with pytest.raises(ModelFileError, match=r"not a periodic-ds model file \(it looks like a text file\)"):
        PeriodicDS.load(p)
    with pytest.raises(ModelFileError, match="not found"):
        PeriodicDS.load(tmp_path / "missing.safetensors")


def _pickle_bytes():
    import pickle

    return pickle.dumps({"weights": [1.0, 2.0]})


def _torch_checkpoint(path):
    import torch

    torch.save({"w": torch.zeros(3)}, path)


def _npz(path):
    np.savez(path, x=np.zeros(3))


@pytest.mark.parametrize("name, make, looks_like", [
    ("model.pkl", lambda p: p.write_bytes(_pickle_bytes()), "a Python pickle"),
    ("model.pt", _torch_checkpoint, "a torch checkpoint"),
    ("model.safetensors", lambda p: p.write_bytes(b""), "an empty file"),
    ("model.bin", lambda p: p.write_bytes(np.random.default_rng(0).bytes(2048)), "unrecognised binary data"),
    ("model.json", lambda p: p.write_text(json.dumps({"format": "periodic-ds-model", "w": [1, 2]})), "a JSON file"),
    ("model.npz", _npz, "a NumPy .npz archive"),
    ("model.npy", lambda p: np.save(p, np.zeros(3)), "a NumPy .npy array"),
], ids=["pickle", "torch", "empty", "random bytes", "json", "npz", "npy"])
def test_files_that_are_not_models_are_named(tmp_path, monkeypatch, name, make, looks_like):
    import pickle

    p = tmp_path / name
    make(p)

    def no_unpickling(*args, **kwargs):
        raise AssertionError("the model loader unpickled a file")

    monkeypatch.setattr(pickle, "load", no_unpickling)
    monkeypatch.setattr(pickle, "loads", no_unpickling)
    with pytest.raises(ModelFileError) as info:
        PeriodicDS.load(p)
    msg = str(info.value)
    assert msg.startswith(f"{p} is not a periodic-ds model file (it looks like {looks_like}")
    assert "written by model.save()" in msg


def test_a_foreign_safetensors_file_is_named(tmp_path):
    from safetensors.numpy import save_file

    p = tmp_path / "weights.safetensors"
    save_file({"w": np.zeros(3, np.float32)}, str(p))
    with pytest.raises(ModelFileError, match="safetensors file without the periodic-ds header"):
        PeriodicDS.load(p)


# ---------------------------------------------------------------- saving is atomic
@pytest.mark.parametrize("exc_type", [OSError, KeyboardInterrupt])
def test_failed_save_keeps_the_old_file_and_no_temp(model_file, tmp_path, monkeypatch, exc_type):
    import safetensors.numpy as stn

    model, _, good = model_file
    target = tmp_path / "model.safetensors"
    target.write_bytes(good)
    real = stn.save_file

    def half_then_fail(tensors, filename, metadata=None):
        real(tensors, filename, metadata=metadata)
        Path(filename).write_bytes(Path(filename).read_bytes()[: len(good) // 2])
        raise exc_type("simulated failure mid-write")

    monkeypatch.setattr(stn, "save_file", half_then_fail)
    with pytest.raises(exc_type, match="simulated"):
        model.save(target)
    assert target.read_bytes() == good
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.safetensors"]
    monkeypatch.setattr(stn, "save_file", real)
    PeriodicDS.load(target)


def test_killed_save_keeps_the_old_file(model_file, tmp_path):
    _, path, good = model_file
    target = tmp_path / "model.safetensors"
    target.write_bytes(good)
    code = ("import os, safetensors.numpy as stn\nfrom pathlib import Path\nfrom periodic_ds import PeriodicDS\n"
            f"m = PeriodicDS.load({str(path)!r})\nreal = stn.save_file\n"
            "def die(t, f, metadata=None):\n    real(t, f, metadata=metadata)\n"
            "    Path(f).write_bytes(Path(f).read_bytes()[:100])\n    os._exit(9)\n"
            f"stn.save_file = die\nm.save({str(target)!r})\n")
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1] / "src"))
    assert subprocess.run([sys.executable, "-c", code], env=env, timeout=120).returncode == 9
    assert target.read_bytes() == good
    PeriodicDS.load(target)


def _only(folder, name):
    assert sorted(p.name for p in folder.iterdir()) == [name], "a temporary file was left behind"


@pytest.mark.parametrize("stage", ["os.fsync", "os.replace"])
def test_a_full_disk_keeps_the_old_file_and_names_the_path(model_file, tmp_path, monkeypatch, stage):
    """ENOSPC where a full disk shows (the flush, delayed allocation) or at the move: old file intact, no temp."""
    import errno

    import periodic_ds.io as pio

    model, _, good = model_file
    target = tmp_path / "model.safetensors"
    target.write_bytes(good)

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(pio.os, stage.split(".")[1], full)
    with pytest.raises(OSError) as info:
        model.save(target)
    assert info.value.errno == errno.ENOSPC
    msg = str(info.value)
    assert str(target) in msg and "No space left on device" in msg and "unchanged" in msg and "free some" in msg
    monkeypatch.undo()
    assert target.read_bytes() == good
    _only(tmp_path, "model.safetensors")
    PeriodicDS.load(target)


@pytest.mark.skipif(sys.platform != "linux", reason="RLIMIT_FSIZE and SIGXFSZ as on Linux")
def test_a_write_the_kernel_refuses_keeps_the_old_file(model_file, tmp_path):
    """A real failed write, not a patch: the process may write at most half a model (RLIMIT_FSIZE → EFBIG)."""
    _, path, good = model_file
    target = tmp_path / "model.safetensors"
    target.write_bytes(good)
    code = ("import resource, signal, errno\nfrom periodic_ds.io import load_arrays, save_arrays\n"
            f"arrays, header = load_arrays({str(path)!r})\nsignal.signal(signal.SIGXFSZ, signal.SIG_IGN)\n"
            f"resource.setrlimit(resource.RLIMIT_FSIZE, ({len(good) // 2}, {len(good) // 2}))\n"
            f"try:\n    save_arrays({str(target)!r}, arrays, header)\nexcept OSError as exc:\n"
            "    print(exc.errno == errno.EFBIG, exc)\n    raise SystemExit(3)\n")  # model.save's own writer
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1] / "src"))
    out = subprocess.run([sys.executable, "-c", code], env=env, timeout=120, capture_output=True, text=True)
    assert out.returncode == 3, out.stderr
    assert out.stdout.startswith("True ") and "could not write" in out.stdout and "unchanged" in out.stdout, out.stdout
    assert target.read_bytes() == good
    _only(tmp_path, "model.safetensors")


def test_a_failed_first_save_leaves_nothing(model_file, tmp_path, monkeypatch):
    import errno

    import periodic_ds.io as pio

    model, _, _ = model_file
    monkeypatch.setattr(pio.os, "fsync", lambda fd: (_ for _ in ()).throw(OSError(errno.ENOSPC, "full")))
    with pytest.raises(OSError, match="nothing was written"):
        model.save(tmp_path / "new.safetensors")
    assert list(tmp_path.iterdir()) == []


def test_saved_files_get_the_umask_permissions(model_file, tmp_path):
    """Atomic saving goes through a temporary file, but the result is not owner-only."""
    model, _, _ = model_file
    old = os.umask(0o027)
    try:
        path = model.save(tmp_path / "m.safetensors")
    finally:
        os.umask(old)
    assert path.stat().st_mode & 0o777 == 0o640
