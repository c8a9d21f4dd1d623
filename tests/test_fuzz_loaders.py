"""Every file loader under fuzzing (hypothesis): hostile bytes raise the project's own errors, fast, writing nothing.

The loaders are one parametrised list, :data:`LOADERS`: a new loader (a ROS
bag reader, say) is fuzzed by adding one :class:`Loader` line with its valid
seed files.  Each loader is fed

* random bytes, and its seeds mutated byte by byte (flips, deletions,
  insertions, repeated chunks, truncation): :func:`test_mutated_and_random_bytes`;
* for the text loaders, tables made of hostile tokens (huge numbers, NaN and
  inf spellings, decimal commas, digits of other scripts, empty fields) in
  several encodings (UTF-16/32, Latin-1, cp1252, a BOM):
  :func:`test_hostile_tables_in_any_encoding`;
* for the binary loaders, ``.npy`` headers that claim any shape and dtype
  over any payload: :func:`test_npy_headers_that_lie`;
* for the model file, structure-aware edits re-saved with a valid checksum
  (wrong types and ranges of each recorded constant, missing, reshaped or
  non-finite arrays), which reach the code behind the checksum:
  :func:`test_model_files_with_a_valid_checksum_and_hostile_content`;
* very long lines and very wide tables: :func:`test_very_long_lines_cost_what_their_size_costs`.

Each call must return, or raise one of :data:`OWN_ERRORS` (the project's
errors), must leave the folder of its input, the working folder and the
temporary folder as they were, and must finish within the hypothesis
``deadline`` (:data:`DEADLINE_MS`).  That deadline catches a hang or a
run-away allocation, not a slow parser: every input here is at most 64 kB,
which the loaders read or refuse in 1-50 ms on this machine; 3 s is 60x
the slowest of those, wide enough for a busy 2-core CI machine.  The one
timing that is a ratio (long lines) is compared with a plain file of the
same size read in the same run.

Runs are deterministic: the ``fuzz`` hypothesis profile below derandomizes
(the same examples every run), keeps no example database and bounds the
examples per test (60; ``PERIODIC_DS_FUZZ_EXAMPLES=5000`` fuzzes longer).
"""

from __future__ import annotations

import os
import tempfile
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from periodic_ds import DemonstrationError, ModelFileError, PeriodicDS, PeriodicSystem, datasets
from periodic_ds.datasets import DatasetNotFoundError

OWN_ERRORS = (DemonstrationError, ModelFileError, DatasetNotFoundError)
DEADLINE_MS = 3000
MAX_BYTES = 1 << 16
EXAMPLES = int(os.environ.get("PERIODIC_DS_FUZZ_EXAMPLES", "60"))  # per test; raise it to fuzz longer by hand
settings.register_profile(
    "fuzz", derandomize=True, database=None, deadline=DEADLINE_MS, max_examples=EXAMPLES, print_blob=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture, HealthCheck.data_too_large])
FUZZ = settings.get_profile("fuzz")


# ----------------------------------------------------------------------------- seeds: valid files of each kind


def _loop(n=120, laps=2.0):
    t = np.linspace(0, 2 * np.pi * laps, n, endpoint=False)
    return t, np.column_stack([np.cos(t) + 0.3 * np.cos(2 * t), np.sin(t)])


def _csv_seeds(_request) -> list[bytes]:
    t, xy = _loop()
    plain = "t,x,y\n" + "".join(f"{a * 0.05:.3f},{x:.6f},{y:.6f}\n" for a, (x, y) in zip(range(len(t)), xy))
    semi = "".join(f"{x:.4f};{y:.4f}\n".replace(".", ",") for x, y in xy)
    spaced = "# a comment\n" + "".join(f"{x:.5e} {y:.5e}\n" for x, y in xy)
    return [plain.encode(), semi.encode(), spaced.encode()]


def _npy_bytes(arr) -> bytes:
    import io

    buf = io.BytesIO()
    np.save(buf, arr)
    return buf.getvalue()


def _npy_seeds(_request) -> list[bytes]:
    _, xy = _loop(60)
    return [_npy_bytes(xy), _npy_bytes(np.stack([xy, 2 * xy]).astype(">f4")), _npy_bytes(np.asfortranarray(xy))]


def _npz_seeds(_request) -> list[bytes]:
    import io

    t, xy = _loop(60)
    out = []
    for save, kwargs in ((np.savez, {"positions": xy}), (np.savez_compressed, {"t": t, "x": xy[:, 0], "y": xy[:, 1]})):
        buf = io.BytesIO()
        save(buf, **kwargs)
        out.append(buf.getvalue())
    return out


def _model_seeds(request) -> list[bytes]:
    return [_model_file(request).read_bytes()]


def _model_file(request) -> Path:
    folder = request.getfixturevalue("tmp_path_factory").mktemp("fuzz-model")
    return request.getfixturevalue("small_model").save(folder / "model.safetensors")


def _page_upload(path):
    from periodic_ds.app import file_to_demonstration

    return file_to_demonstration(path)


@dataclass(frozen=True)
class Loader:
    """One loader under fuzzing: how it is called on a path, the suffix its files have, and valid seed files."""

    name: str
    suffix: str
    load: Callable[[Path], object]
    seeds: Callable[[pytest.FixtureRequest], list[bytes]]
    write: Callable[[Path, bytes], Path] | None = None  # a loader of folders (a ROS 2 bag) writes its own layout


#: The loaders; add one line to fuzz another (e.g. ``Loader("ros1 bag", ".bag", lambda p: datasets.load(p,
#: topic="/ee_pose"), _bag_seeds)``).
LOADERS = [
    Loader("csv", ".csv", datasets.load_file, _csv_seeds),
    Loader("txt", ".txt", lambda p: datasets.load_file(p, dt=0.05, time_column=None, nan="interpolate"), _csv_seeds),
    Loader("npy", ".npy", datasets.load_file, _npy_seeds),
    Loader("npz", ".npz", datasets.load_file, _npz_seeds),
    Loader("load_spec", ".csv", lambda p: datasets.load_spec(str(p)), _csv_seeds),
    Loader("page upload", ".csv", _page_upload, _csv_seeds),
    Loader("PeriodicDS.load", ".safetensors", PeriodicDS.load, _model_seeds),
    Loader("PeriodicSystem.load", ".safetensors", PeriodicSystem.load, _model_seeds),
]
TEXT = [ld for ld in LOADERS if ld.suffix in (".csv", ".txt")]
BINARY = [ld for ld in LOADERS if ld.suffix in (".npy", ".npz")]


# ----------------------------------------------------------------------------- the property


def _snapshot(*folders: Path) -> dict:
    out = {}
    for folder in folders:
        for root, dirs, files in os.walk(folder):
            for name in dirs + files:
                p = Path(root) / name
                st_ = p.lstat()
                out[str(p)] = (st_.st_size, st_.st_mtime_ns)
    return out


@pytest.fixture
def sandbox(tmp_path, monkeypatch):
    """A working folder and a temporary folder of the test's own, so that a write anywhere near is seen."""
    work, temp = tmp_path / "cwd", tmp_path / "tmp"
    work.mkdir()
    temp.mkdir()
    monkeypatch.chdir(work)
    monkeypatch.setattr(tempfile, "tempdir", str(temp))
    monkeypatch.setenv("TMPDIR", str(temp))
    return tmp_path


def check_loader(loader: Loader, data: bytes, sandbox: Path):
    """Call ``loader`` on a file holding ``data``: it returns or raises its own error, and writes nothing."""
    with tempfile.TemporaryDirectory(dir=sandbox) as folder:
        path = loader.write(Path(folder), data) if loader.write else Path(folder) / f"input{loader.suffix}"
        if loader.write is None:
            path.write_bytes(data)
        before = _snapshot(sandbox)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # a DefaultDtWarning or a loader's note is not a failure
                loader.load(path)
        except OWN_ERRORS as exc:
            assert str(exc).strip(), f"{loader.name}: an empty error message"
        after = _snapshot(sandbox)
        assert after == before, f"{loader.name} wrote or changed {sorted(set(after) ^ set(before))[:5]}"


# ----------------------------------------------------------------------------- strategies


@st.composite
def mutated(draw, seeds: list[bytes]) -> bytes:
    """A seed file with 1-8 byte-level mutations."""
    data = bytearray(draw(st.sampled_from(seeds)))
    for _ in range(draw(st.integers(1, 8))):
        kind = draw(st.sampled_from(["flip", "set", "delete", "insert", "repeat", "truncate"]))
        i = draw(st.integers(0, max(len(data) - 1, 0)))
        if kind == "flip" and data:
            data[i] ^= 1 << draw(st.integers(0, 7))
        elif kind == "set" and data:
            data[i] = draw(st.sampled_from([0, 0xFF, 0x7F, 0x80, ord("9"), ord("-"), ord(","), ord("\n"), ord("{")]))
        elif kind == "delete":
            del data[i:i + draw(st.integers(1, 64))]
        elif kind == "insert":
            data[i:i] = draw(st.binary(min_size=1, max_size=64))
        elif kind == "repeat":
            data[i:i] = data[i:i + draw(st.integers(1, 256))] * draw(st.integers(2, 20))
        elif kind == "truncate":
            del data[i:]
    return bytes(data[:MAX_BYTES])


TOKENS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-10 ** 400, 10 ** 400).map(str),
    st.sampled_from(["1e308", "1.8e308", "-1e400", "1e-400", "nan", "NaN", "-nan", "inf", "-Infinity", "∞", "1,5",
                     "0x1p3", "1_000", "١٢٣", "१२", "1e", "e5", ".", "+", "--1", "", " ", "\x00", "\ufeff1",
                     "t", "x", "time", "1.0.0", "9" * 400]),
    st.text(max_size=6),
)


@st.composite
def hostile_table(draw) -> bytes:
    """A table of hostile tokens, or a good loop with some cells replaced, in some encoding."""
    sep = draw(st.sampled_from([",", ";", "\t", " ", ", ", "|"]))
    if draw(st.booleans()):
        _, xy = _loop(draw(st.integers(20, 200)))
        rows = [[f"{x:.6g}", f"{y:.6g}"] for x, y in xy]
        for _ in range(draw(st.integers(1, 6))):
            r, c = draw(st.integers(0, len(rows) - 1)), draw(st.integers(0, 1))
            rows[r][c] = draw(TOKENS)
    else:
        width = draw(st.integers(1, 6))
        rows = draw(st.lists(st.lists(TOKENS, min_size=width, max_size=width + draw(st.integers(0, 1))),
                             max_size=60))
    text = "\n".join(sep.join(r) for r in rows)
    if draw(st.booleans()):
        text = draw(st.sampled_from(["t,x,y", "x y", "# header", "ä,ö", ""])) + "\n" + text
    encoding = draw(st.sampled_from(["utf-8", "utf-8-sig", "utf-16", "utf-16-le", "utf-32", "latin-1", "cp1252"]))
    newline = draw(st.sampled_from(["\n", "\r\n", "\r"]))
    return text.replace("\n", newline).encode(encoding, errors="replace")[:MAX_BYTES]


@st.composite
def npy_claims(draw) -> bytes:
    """An ``.npy`` whose header claims any shape and dtype, over a payload of any length."""
    shape = tuple(draw(st.lists(st.one_of(st.integers(0, 300), st.integers(-3, 10 ** 19)), max_size=4)))
    descr = draw(st.sampled_from(["<f8", ">f8", "<f4", "<i8", "|u1", "<c16", "|O", "|b1", "<U5", "|V8", "<M8[s]",
                                  "<f16", "[('a', '<f8')]"]))
    fortran = draw(st.sampled_from(["False", "True", "1", "'no'"]))
    h = f"{{'descr': {descr if descr.startswith('[') else repr(descr)}, 'fortran_order': {fortran}, " \
        f"'shape': {shape!r}, }}"
    h += " " * ((64 - (10 + len(h) + 1) % 64) % 64) + "\n"
    payload = draw(st.one_of(st.binary(max_size=2048), st.integers(0, 4096).map(lambda n: np.arange(n // 8, dtype=
                                                                                                      "<f8").tobytes())))
    version = draw(st.sampled_from([b"\x01\x00", b"\x02\x00", b"\x03\x00", b"\x09\x00"]))
    size = len(h).to_bytes(2 if version == b"\x01\x00" else 4, "little")
    return b"\x93NUMPY" + version + size + h.encode() + payload


# ----------------------------------------------------------------------------- the tests


@pytest.mark.parametrize("loader", LOADERS, ids=[ld.name for ld in LOADERS])
def test_mutated_and_random_bytes(loader, request, sandbox):
    seeds = loader.seeds(request)
    for seed in seeds:  # the seeds themselves load (else the mutations would test nothing)
        check_loader(loader, seed, sandbox)

    @FUZZ
    @given(data=st.one_of(mutated(seeds), st.binary(max_size=2048), st.just(b""),
                          st.integers(0, 200).map(lambda n: seeds[0][:n])))
    def run(data):
        check_loader(loader, data, sandbox)

    run()


@pytest.mark.parametrize("loader", TEXT, ids=[ld.name for ld in TEXT])
def test_hostile_tables_in_any_encoding(loader, sandbox):
    @FUZZ
    @given(data=hostile_table())
    def run(data):
        check_loader(loader, data, sandbox)

    run()


@pytest.mark.parametrize("loader", BINARY, ids=[ld.name for ld in BINARY])
def test_npy_headers_that_lie(loader, sandbox):
    import io
    import zipfile

    def as_file(npy: bytes) -> bytes:
        if loader.suffix == ".npy":
            return npy
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w") as zf:
            zf.writestr("x.npy", npy)
        return buf.getvalue()

    @FUZZ
    @given(data=npy_claims())
    def run(data):
        check_loader(loader, as_file(data), sandbox)

    run()


def test_the_seeds_load(request, sandbox):
    """What the mutations start from is valid: each seed loads (checked once here, without fuzzing)."""
    for loader in LOADERS:
        for seed in loader.seeds(request):
            path = sandbox / f"seed{loader.suffix}"
            path.write_bytes(seed)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                assert loader.load(path) is not None, loader.name


HOSTILE_VALUES = st.sampled_from([None, "x", "", -1, 0, 1, 2.5, -1e-300, 1e308, 1e200, 3000, 10 ** 9, float("nan"),
                                  float("inf"), -float("inf"), 10 ** 30, 10 ** 6, [], [1, 2], {}, {"mode": "medoid"},
                                  True])


@st.composite
def model_edits(draw, arrays: dict, header: dict) -> tuple[dict, dict]:
    """A model file's arrays and header with 1-4 hostile edits (to be re-saved with a valid checksum)."""
    arrays = {k: np.array(v) for k, v in arrays.items()}
    header = {k: (dict(v) if isinstance(v, dict) else v) for k, v in header.items()
              if k not in ("format", "format_version", "sha256")}
    for _ in range(draw(st.integers(1, 4))):
        kind = draw(st.sampled_from(["value", "drop key", "record", "array", "drop array", "extra array"]))
        if kind in ("value", "drop key"):
            part = draw(st.sampled_from(["fitted", "params", "training"]))
            record = header.get(part)
            if not isinstance(record, dict) or not record:
                continue
            key = draw(st.sampled_from(sorted(record)))
            if kind == "value":
                record[key] = draw(HOSTILE_VALUES)
            else:
                del record[key]
        elif kind == "record":
            header[draw(st.sampled_from(["fitted", "params", "training", "library_version"]))] = draw(HOSTILE_VALUES)
        elif kind == "array":
            name = draw(st.sampled_from(sorted(arrays)))
            a = arrays[name]
            how = draw(st.sampled_from(["nan", "inf", "huge", "zero", "flat", "transpose", "shorter", "empty",
                                        "int", "float32", "scalar"]))
            if how in ("nan", "inf", "huge", "zero") and a.size:
                a = a.astype(float).copy()
                a.flat[draw(st.integers(0, a.size - 1))] = {"nan": np.nan, "inf": np.inf, "huge": 1e300,
                                                            "zero": 0.0}[how]
            elif how == "flat":
                a = a.reshape(-1)
            elif how == "transpose":
                a = np.ascontiguousarray(a.T)
            elif how == "shorter" and a.ndim and a.shape[0] > 1:
                a = a[: a.shape[0] // 2]
            elif how == "empty":
                a = a.reshape(-1)[:0]
            elif how == "int":
                a = a.astype(np.int64)
            elif how == "float32":
                a = a.astype(np.float32)
            elif how == "scalar":
                a = np.array(3.0)
            arrays[name] = a
        elif kind == "drop array" and len(arrays) > 1:
            del arrays[draw(st.sampled_from(sorted(arrays)))]
        elif kind == "extra array":
            arrays[draw(st.sampled_from(["energy.extra", "demo.99", "gp.X2", "phase.loop"]))] = np.zeros((3, 2))
    return arrays, header


@pytest.mark.parametrize("load", [PeriodicDS.load, PeriodicSystem.load], ids=["PeriodicDS", "PeriodicSystem"])
def test_model_files_with_a_valid_checksum_and_hostile_content(load, request, sandbox):
    """Edits behind a valid checksum (what a buggy writer makes): refused with ModelFileError, or a usable model.

    A file that loads must give finite velocities wherever the state is: the
    controller's guarantee (never NaN) rests on what the file holds.
    """
    from periodic_ds.io import load_arrays, save_arrays

    arrays, header = load_arrays(_model_file(request))
    states = np.array([[0.0, 0.0], [1e6, -1e6], [0.3, 0.1]])
    loader = Loader("edited model", ".safetensors", load, _model_seeds)

    @FUZZ
    @given(edit=model_edits(arrays, header))
    def run(edit):
        with tempfile.TemporaryDirectory(dir=sandbox) as folder:
            try:
                path = save_arrays(Path(folder) / "edited.safetensors", *edit)
            except (TypeError, ValueError):
                return  # the writer refuses it (e.g. a NaN it cannot hash): nothing to read
            data = path.read_bytes()
        check_loader(loader, data, sandbox)
        with tempfile.TemporaryDirectory(dir=sandbox) as folder:
            path = Path(folder) / "edited.safetensors"
            path.write_bytes(data)
            try:
                model = load(path)
            except ModelFileError:
                return
            system = model if isinstance(model, PeriodicSystem) else model.system_
            x = np.vstack([states[:, :1] @ np.ones((1, system.n_features)), system.demonstrations[0][:5]])
            assert np.all(np.isfinite(x))
            assert np.all(np.isfinite(system.velocity(x))), "a model file that loads gives a non-finite velocity"

    run()


@pytest.mark.parametrize("loader", TEXT[:2], ids=[ld.name for ld in TEXT[:2]])
def test_very_long_lines_cost_what_their_size_costs(loader, sandbox):
    """A 1 MB line, a 10⁴-column table and 10⁵ short lines are refused (or read) at most 20x the cost of
    reading a plain 1 MB table in the same run (plus 0.3 s): no parser goes quadratic on a long line."""
    _, xy = _loop(30_000)
    plain = "".join(f"{x:.12f},{y:.12f}\n" for x, y in xy).encode()[: 1 << 20]
    plain = plain[: plain.rindex(b"\n") + 1]
    hostile = {
        "one 1 MB line of numbers": ",".join(["0.125"] * ((1 << 20) // 6)).encode(),
        "one 1 MB line of text": b"x" * (1 << 20),
        "a 1 MB header line then data": b"a" * (1 << 20) + b"\n" + plain[:50_000],
        "10^4 columns over 50 lines": (",".join(["1.5"] * 10_000) + "\n").encode() * 50,
        "10^5 lines of one token": b"1\n" * 100_000,
        "a 1 MB line inside a good file": plain[:50_000] + b"7" * (1 << 20) + b"\n" + plain[:50_000],
    }

    def cost(data):
        t0 = time.perf_counter()
        check_loader(loader, data, sandbox)
        return time.perf_counter() - t0

    reference = min(cost(plain) for _ in range(2))
    for name, data in hostile.items():
        took = cost(data)
        assert took < 20 * reference + 0.3, f"{name}: {took:.2f} s against {reference:.2f} s for a plain table"
