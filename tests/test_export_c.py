"""The C export (:mod:`periodic_ds.export_c`): one C99 file that computes ``system.velocity``.

Agreement tolerance.  The C file and the compiled kernel are two float64
evaluations of the same formula in the same order: the C code transcribes
``_runtime_numba`` operation by operation (each sum accumulated in the
kernel's order, its vectorisable ``exp`` reproduced bit for bit) and calls
the same libm functions (``exp``, ``log1p``, ``tanh``, ``sin``, ``cos``,
``sqrt``).  It is compiled with ``-ffp-contract=off``, so no multiply-add is
fused.  What remains is rounding of three kinds: a different libm (each
call within an ulp or so of the true value); the flow energy's hidden
``tanh``, which the C file takes from the kernel's vectorisable ``exp`` (a
last-bit difference in ``Φ``); and, for 3-D skills, the frame's matrix
products, which NumPy hands to BLAS (its own summation order, possibly
fused).  Two places amplify such last bits: the tracking law's difference
``z − f(p)``, and next to the flow's centre the difference ``Φ(x) − Φ(x_c)``
that ``∇V`` is made of, by ``‖Φ‖ / ‖Φ(x) − Φ(x_c)‖`` (about ``1e5`` at
``1e-5`` normalised units from the centre, where the centre states below
lie).  That leaves the velocities within about ``1e-10`` of each other
relative to each state's velocity, and ``RTOL = 1e-9`` per state (the
issue's bound) sits above it and six orders of magnitude below what a wrong
branch, sign or constant does (``1e-3`` of the speed or more).

The states cover the loop, the box around it (feasible and infeasible
corrections), ten times the demonstration's box, the centre (``∇V ≈ 0``) and
states beyond the far guard.
"""

from __future__ import annotations

import ctypes
import re
import shutil
import subprocess

import numpy as np
import pytest
import torch

from periodic_ds import Demonstration, NotFittedError, PeriodicDS
from periodic_ds.export_c import c_source, export_c
from test_architecture import _graph

torch.set_num_threads(1)

RTOL = 1e-9
CC = shutil.which("cc")
needs_cc = pytest.mark.skipif(CC is None, reason="no C compiler (cc) on PATH: the C export's compile tests need one")
CFLAGS = ["-std=c99", "-O2", "-Wall", "-Wextra", "-pedantic", "-Werror", "-ffp-contract=off"]
FIT = dict(epochs=200, n_init=1, gp_max_points=100, random_state=0, energy_type="neum")


def _rotation(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


@pytest.fixture(scope="module")
def planar_model(rose):
    return PeriodicDS(**FIT).fit(rose)


@pytest.fixture(scope="module")
def planar(planar_model):
    return planar_model.system_


@pytest.fixture(scope="module")
def flow(rose):
    return PeriodicDS(**{**FIT, "energy_type": "flow", "epochs": 100}).fit(rose).system_


@pytest.fixture(scope="module")
def spatial(rose):
    """The rose loop bent out of its plane, tilted by 35° and shifted (as in test_model3d)."""
    p = rose.positions
    local = np.column_stack([p, 0.08 * p[:, 0] * p[:, 1] + 0.03 * p[:, 0]])
    demo = Demonstration(local @ _rotation([1.0, 2.0, 0.0], np.deg2rad(35.0)).T + [0.4, -0.1, 0.5], dt=rose.dt)
    return PeriodicDS(**FIT, track_gain=4.0).fit(demo).system_


class Compiled:
    """A C export compiled as a shared library: ``velocity(x (n, D)) -> v (n, D), feasible (n), codes (n)``."""

    def __init__(self, system, folder, name="model", prefix="periodic_ds", flags=()):
        src = export_c(system, folder / f"{name}.c", prefix=prefix)
        lib = folder / f"{name}.so"
        out = subprocess.run([CC, *CFLAGS, *flags, "-fPIC", "-shared", str(src), "-o", str(lib), "-lm"],
                             capture_output=True, text=True)
        assert out.returncode == 0 and not out.stderr, out.stderr
        self.text = src.read_text()
        self.dim = system.n_features
        dll = ctypes.CDLL(str(lib))
        ptr = np.ctypeslib.ndpointer(np.float64, flags="C_CONTIGUOUS")
        self._vf = getattr(dll, f"{prefix}_velocity_feasible")
        self._vf.argtypes = [ptr, ptr, ctypes.POINTER(ctypes.c_int)]
        self._vf.restype = ctypes.c_int
        self._v = getattr(dll, f"{prefix}_velocity")
        self._v.argtypes = [ptr, ptr]
        self._v.restype = ctypes.c_int

    def velocity(self, X):
        X = np.ascontiguousarray(np.atleast_2d(X), float)
        v = np.full_like(X, np.nan)
        feas = np.empty(len(X), bool)
        codes = np.empty(len(X), int)
        ok = ctypes.c_int(-1)
        for i, x in enumerate(X):
            vi = np.full(self.dim, np.nan)
            codes[i] = self._vf(np.ascontiguousarray(x), vi, ctypes.byref(ok))
            v[i], feas[i] = vi, bool(ok.value)
        return v, feas, codes

    def velocity_plain(self, x):
        v = np.full(self.dim, np.nan)
        return v, self._v(np.ascontiguousarray(x, float), v)


def _states(system, n=10_000, seed=0):
    """``n`` states (and group labels): loop, box, ten times the box, centre, beyond the far guard."""
    rng = np.random.default_rng(seed)
    demo = np.vstack(system.demonstrations)
    d = demo.shape[1]
    lo, hi = demo.min(0), demo.max(0)
    mid, half = (lo + hi) / 2, (hi - lo) / 2
    counts = {"loop": 3 * n // 10, "box": n // 4, "far": n // 4, "centre": n // 10}
    counts["guard"] = n - sum(counts.values())
    groups = {
        "loop": demo[rng.integers(0, len(demo), counts["loop"])]
        + rng.normal(scale=0.01, size=(counts["loop"], d)) * half,
        "box": mid + rng.uniform(-1.5, 1.5, size=(counts["box"], d)) * half,
        "far": mid + rng.uniform(-10, 10, size=(counts["far"], d)) * half,
        "centre": np.vstack([system.center, system.center
                             + rng.normal(scale=1e-4, size=(counts["centre"] - 1, d)) * half]),
    }
    u = rng.normal(size=(counts["guard"], d))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    groups["guard"] = mid + u * (system.scale * 10 ** rng.uniform(3.5, 12, size=(counts["guard"], 1)))
    X = np.vstack(list(groups.values()))
    labels = np.repeat(list(groups), [len(g) for g in groups.values()])
    return X, labels


def _assert_agrees(compiled, system, n=10_000):
    X, labels = _states(system, n)
    assert len(X) == n
    ref, ref_ok = system.velocity_and_feasible(X)
    v, ok, codes = compiled.velocity(X)
    assert np.all(codes == 0)
    norm = np.linalg.norm(ref, axis=1)
    err = np.abs(v - ref).max(axis=1)
    bad = ~(err <= RTOL * norm) & ~np.all(v == ref, axis=1)
    assert not bad.any(), (f"{bad.sum()} states disagree, worst relative difference "
                           f"{np.max(err / np.maximum(norm, 1e-300)):.2e} in {sorted(set(labels[bad]))}")
    np.testing.assert_array_equal(ok, ref_ok)
    # the draw reaches every branch: feasible and infeasible corrections (not only the far guard's), the guard
    assert (~ok & (labels != "guard")).sum() >= 50 and ok.sum() >= n // 10 and np.mean(ok[labels == "loop"]) > 0.9
    assert not ok[labels == "guard"].any()
    assert np.all(np.linalg.norm(v, axis=1) <= system.speed_limit * (1 + 1e-12))
    return X


def _macro(text, name):
    m = re.search(rf"^#define {name} \(?([^ )]+)\)?", text, re.M)
    assert m, f"{name} missing"
    return m.group(1)


def _c_array(text, name):
    m = re.search(rf"static const double {name}\[(\d+)\] = \{{(.*?)\}};", text, re.S)
    assert m, f"{name} missing"
    values = np.array([float(t) for t in m.group(2).replace("\n", " ").split(",")])
    assert len(values) == int(m.group(1))
    return values


# ------------------------------------------------------------------ text (no compiler needed)
def test_numbers_read_back_exactly(spatial):
    """Every array of the kernel's state is in the file, and each literal parses back to the same double."""
    k = spatial.kernel_state
    text = c_source(spatial)
    for name, arr in [("pds_E", k.energy), ("pds_gp_X", k.gp_X.T), ("pds_gp_A", k.gp_alpha), ("pds_gp_M", k.gp_y_mean),
                      ("pds_PH", k.phase), ("pds_tr_X", k.track_X.T), ("pds_tr_A", k.track_alpha),
                      ("pds_tr_M", k.track_y_mean), ("pds_frame_origin", spatial.frame_origin),
                      ("pds_frame_basis", spatial.frame_basis)]:
        np.testing.assert_array_equal(_c_array(text, name), np.asarray(arr, float).reshape(-1), err_msg=name)
    assert float(_macro(text, "PDS_RATE")) == k.rate and float(_macro(text, "PDS_SCALE")) == k.scale
    assert float(_macro(text, "PDS_K_TRACK")) == k.k_track


def test_interface_macros_and_includes(spatial, planar):
    text = c_source(spatial)
    assert int(_macro(text, "PERIODIC_DS_DIM")) == 3
    assert int(_macro(text, "PERIODIC_DS_N_TRACKED")) == 1
    assert float(_macro(text, "PERIODIC_DS_MAX_SPEED")) == spatial.speed_limit
    assert float(_macro(text, "PERIODIC_DS_TEMPO")) == 1.0
    assert "int periodic_ds_velocity(const double *x, double *v)" in text
    lines = text.splitlines()
    includes = {ln[len("#include <"):-1]: i for i, ln in enumerate(lines) if ln.startswith("#include <")}
    assert set(includes) == {"math.h", "stdint.h", "string.h", "emmintrin.h", "immintrin.h"}
    for header in ("emmintrin.h", "immintrin.h"):  # the intrinsics only behind a preprocessor test
        assert lines[includes[header] - 1].startswith("#if")
    fast = planar.with_tempo(1.7)
    assert float(_macro(c_source(fast), "PERIODIC_DS_TEMPO")) == 1.7
    assert float(_macro(c_source(fast), "PERIODIC_DS_MAX_SPEED")) == fast.speed_limit
    assert "double pds_tr_X[" not in c_source(planar) and int(_macro(c_source(planar), "PERIODIC_DS_DIM")) == 2


def test_the_flow_file_has_the_flow_and_no_paper_energy(flow, planar):
    """Both energies' code is in every file (the package's one source); the parameters select one of them."""
    assert "#define PDS_N_LAYERS" in c_source(flow) and "#define PDS_L_W1" not in c_source(flow)
    assert "#define PDS_L_W1" in c_source(planar) and "#define PDS_N_LAYERS" not in c_source(planar)
    assert int(_macro(c_source(flow), "PDS_FLOW")) == 1 and int(_macro(c_source(planar), "PDS_FLOW")) == 0


def test_export_writes_the_source_atomically(planar, tmp_path):
    path = tmp_path / "sub" / "model.c"
    assert export_c(planar, path) == path
    assert path.read_text() == c_source(planar)
    with pytest.raises(ValueError, match="prefix"):
        export_c(planar, path, prefix="not an identifier")
    assert path.read_text() == c_source(planar)  # a failed export leaves the old file
    assert sorted(p.name for p in path.parent.iterdir()) == ["model.c"]  # and no temporary file


def test_takes_a_system_or_a_fitted_estimator(planar_model, tmp_path):
    assert c_source(planar_model) == c_source(planar_model.system_)
    # the methods model.export_c and system.export_c write the same file
    assert planar_model.export_c(tmp_path / "a.c").read_text() == c_source(planar_model)
    assert planar_model.system_.export_c(tmp_path / "b.c", prefix="r").read_text() == c_source(planar_model,
                                                                                                prefix="r")
    with pytest.raises(NotFittedError):
        c_source(PeriodicDS())
    with pytest.raises(TypeError, match="PeriodicSystem"):
        c_source(object())


# ------------------------------------------------------------------ compiled
@needs_cc
def test_planar_phase_law_agrees_with_velocity(planar, tmp_path):
    assert planar.tangential == "phase"
    _assert_agrees(Compiled(planar, tmp_path), planar)


@needs_cc
@pytest.mark.parametrize("tangential", ["speed", "none", "floor"])
def test_other_tangential_laws_agree(planar, tmp_path, tangential):
    system = planar.replace(tangential=tangential)
    _assert_agrees(Compiled(system, tmp_path), system)


@needs_cc
def test_tempo_agrees(planar, tmp_path):
    system = planar.with_tempo(1.7)
    X = _assert_agrees(Compiled(system, tmp_path), system, n=2000)
    assert np.abs(system.velocity(X[:100]) - planar.velocity(X[:100])).max() > 0.1 * planar.max_speed


@needs_cc
def test_flow_energy_agrees(flow, tmp_path):
    assert flow.kernel_state.energy_kind == "flow"
    _assert_agrees(Compiled(flow, tmp_path), flow)


@needs_cc
def test_three_dimensional_skill_agrees(spatial, tmp_path):
    assert spatial.n_features == 3 and spatial.kernel_state.q == 1
    _assert_agrees(Compiled(spatial, tmp_path), spatial)


@needs_cc
@pytest.mark.parametrize("which", ["planar", "spatial"])
def test_non_finite_input_returns_nonzero_and_zeros(which, request, tmp_path):
    system = request.getfixturevalue(which)
    c = Compiled(system, tmp_path)
    x = np.asarray(system.demonstrations[0][0], float)
    v, code = c.velocity_plain(x)
    assert code == 0 and np.all(np.isfinite(v)) and np.linalg.norm(v) > 0
    for i in range(system.n_features):
        for bad in (np.nan, np.inf, -np.inf):
            xb = x.copy()
            xb[i] = bad
            v, code = c.velocity_plain(xb)
            assert code != 0 and np.all(v == 0.0), (i, bad)
            v, ok, codes = c.velocity(xb[None])
            assert codes[0] != 0 and not ok[0] and np.all(v == 0.0)


DRIVER = r"""
#include <stdio.h>
int a_velocity(const double *x, double *v);
int b_velocity(const double *x, double *v);
int main(void)
{
    double x[2], va[2], vb[2];
    while (scanf("%lf %lf", &x[0], &x[1]) == 2) {
        int ca = a_velocity(x, va), cb = b_velocity(x, vb);
        printf("%d %.17g %.17g %d %.17g %.17g\n", ca, va[0], va[1], cb, vb[0], vb[1]);
    }
    return 0;
}
"""


@needs_cc
def test_links_into_a_program_with_libm_only(planar, flow, tmp_path):
    """Two exports (prefixes ``a`` and ``b``) link into one program with ``cc -std=c99 -O2 ... -lm``."""
    export_c(planar, tmp_path / "a.c", prefix="a")
    export_c(flow, tmp_path / "b.c", prefix="b")
    (tmp_path / "main.c").write_text(DRIVER)
    exe = tmp_path / "drive"
    out = subprocess.run([CC, "-std=c99", "-O2", "-ffp-contract=off", str(tmp_path / "main.c"), str(tmp_path / "a.c"),
                          str(tmp_path / "b.c"), "-o", str(exe), "-lm"], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    X = _states(planar, 200, seed=1)[0]
    lines = "".join(f"{float(a)!r} {float(b)!r}\n" for a, b in X)
    run = subprocess.run([str(exe)], input=lines, capture_output=True, text=True, check=True)
    rows = np.array([[float(t) for t in line.split()] for line in run.stdout.splitlines()])
    assert rows.shape == (len(X), 6) and np.all(rows[:, [0, 3]] == 0)
    for cols, system in (([1, 2], planar), ([4, 5], flow)):
        ref = system.velocity(X)
        np.testing.assert_array_less(np.abs(rows[:, cols] - ref).max(1), RTOL * np.linalg.norm(ref, axis=1) + 1e-300)


def _cpu_has_avx2():
    try:
        with open("/proc/cpuinfo") as fh:
            return " avx2" in fh.read()
    except OSError:
        return False


@needs_cc
@pytest.mark.parametrize("which", ["planar", "flow", "spatial"])
def test_every_vector_path_gives_the_scalar_codes_doubles(which, request, tmp_path):
    """Scalar only, SSE2 only, run-time AVX2 dispatch and (where the CPU has it) -mavx2: identical velocities."""
    system = request.getfixturevalue(which)
    X = _states(system, 2000, seed=3)[0]
    variants = {"scalar": ["-DPERIODIC_DS_NO_SIMD"], "sse2": ["-DPERIODIC_DS_NO_DISPATCH"], "dispatch": []}
    if _cpu_has_avx2():
        variants["avx2"] = ["-mavx2"]
    out = {name: Compiled(system, tmp_path, name, flags=flags).velocity(X)[0] for name, flags in variants.items()}
    for name, v in out.items():
        np.testing.assert_array_equal(v, out["scalar"], err_msg=name)


@needs_cc
def test_prefixed_export_equals_the_default_one(planar, tmp_path):
    X = _states(planar, 300, seed=2)[0]
    v1 = Compiled(planar, tmp_path, "one").velocity(X)[0]
    v2 = Compiled(planar, tmp_path, "two", prefix="left_arm").velocity(X)[0]
    np.testing.assert_array_equal(v1, v2)


def test_export_c_sits_below_the_system():
    """``export_c`` reaches the kernels but not the system, so that ``PeriodicSystem`` can delegate to it."""
    edges, _ = _graph()
    reached, todo = set(), ["periodic_ds.export_c"]
    while todo:
        for t in edges.get(todo.pop(), ()):
            if t not in reached:
                reached.add(t)
                todo.append(t)
    assert "periodic_ds.runtime" in reached and "periodic_ds._runtime_numba" in reached
    above = ("system", "fit", "tuning", "verify", "evaluation", "cli", "sim", "plotting", "baselines", "benchmark")
    assert not [r for r in reached if r.split(".")[1:2] and r.split(".")[1] in above]
