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
from importlib import resources
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from periodic_ds import Demonstration, NotFittedError, PeriodicDS
from periodic_ds.datasets import synthetic_wiping
from periodic_ds.export_c import MAIN_SOURCE, PARAMETERS, c_parameters, c_source, export_c, source_folder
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


@pytest.fixture(scope="module")
def wiping():
    """A pose demonstration: a wiping loop turned by 25° about x, the tool tilting ±15° with the phase."""
    return synthetic_wiping(n_laps=3, n_per_lap=150, period=4.0, plane_tilt_deg=25.0)


@pytest.fixture(scope="module")
def pose_spatial(wiping):
    return PeriodicDS(**FIT, track_max_points=300, track_gain=5.0).fit(wiping).system_


@pytest.fixture(scope="module")
def pose_planar(wiping):
    """The same tool motion over the loop's first two coordinates: a planar pose skill."""
    demo = Demonstration(wiping.positions[:, :2], dt=wiping.dt, orientations=wiping.orientations)
    return PeriodicDS(**FIT, track_max_points=300, track_gain=3.0).fit(demo).system_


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


# ------------------------------------------------------------------ the sources as C
SOURCES = ("periodic_ds.c", "pds_simd.h", "pds_exp.h", "pds_sums.h", "pds_energy.h", "pds_rotation.h")
LINT = ["-std=c99", "-Wall", "-Wextra", "-pedantic", "-Werror", "-Wshadow", "-Wstrict-prototypes",
        "-Wmissing-prototypes", "-Wconversion", "-Wdouble-promotion"]


def test_the_sources_ship_as_package_data():
    """``importlib.resources`` finds the C files, pyproject ships them, and the export uses each of them."""
    folder = resources.files("periodic_ds") / "_c"
    assert str(source_folder()) == str(folder)
    assert sorted(p.name for p in folder.iterdir() if p.name.endswith((".c", ".h"))) == sorted(SOURCES)
    pyproject = (Path(__file__).parents[1] / "pyproject.toml").read_text()
    assert re.search(r'^"periodic_ds" = \["_c/\*\.c", "_c/\*\.h"\]', pyproject, re.M)
    included = set(re.findall(r'^#include "([^"]+)"', "".join((folder / n).read_text() for n in SOURCES), re.M))
    assert included == set(SOURCES[1:]) | {PARAMETERS} and MAIN_SOURCE == SOURCES[0]


def test_the_export_is_one_file_with_no_local_include(spatial):
    text = c_source(spatial)
    assert '#include "' not in text and text.count("PDS_FN(gp)") == 2  # the sums twice: plain, AVX2


@needs_cc
@pytest.mark.parametrize("which", ["planar", "flow", "spatial", "pose_spatial", "pose_planar"])
def test_the_shipped_sources_compile_lint_clean_as_c(which, request, tmp_path):
    """The package's own files, compiled where they are, with a generated header, under strict warnings.

    Every configuration (paper/flow energy, planar/tracked, pose, the other tangential laws; scalar,
    SSE2, run-time dispatch, AVX2) with ``-Wall -Wextra -pedantic -Werror`` and more (``LINT``).
    """
    system = request.getfixturevalue(which)
    variants = [[], ["-DPERIODIC_DS_NO_SIMD"], ["-DPERIODIC_DS_NO_DISPATCH"], ["-mavx2"]]
    systems = [system] + ([system.replace(tangential=t) for t in ("speed", "none", "floor")] if which == "planar"
                          else [])
    folder = Path(str(source_folder()))
    for i, s in enumerate(systems):
        inc = tmp_path / f"inc{i}"
        inc.mkdir()
        (inc / PARAMETERS).write_text(c_parameters(s, prefix="lint"))
        for flags in variants:
            out = subprocess.run([CC, *LINT, *flags, "-O2", "-I", str(inc), "-c", str(folder / MAIN_SOURCE),
                                  "-o", str(tmp_path / "lint.o")], capture_output=True, text=True)
            assert out.returncode == 0 and not out.stderr, (s.tangential, flags, out.stderr[:4000])


# ------------------------------------------------------------------ rotations in C (pds_rotation.h)
U = np.finfo(float).eps / 2  # the unit roundoff u = 2^-53
#: exp: |r|^2 (3u) and its sqrt (u/2) give |r| within 2u; libm's sin and cos are within an ulp (2u); the factor
#: sin(|r|/2)/|r| has condition |(|r|/2) cot(|r|/2) - 1| <= 1 in |r| on [0, pi], so it is within 2u + 2u + u
#: (the division), each q_i within 6u, and cos(|r|/2) within (pi/2)(2u) + 2u < 6u absolutely.  SciPy's from_rotvec
#: makes the same operations (its series below 1e-3), so the two unit quaternions differ by at most 12u each entry.
TOL_EXP = 12 * U
#: log: |u| within 2u; atan2 within an ulp, and its condition in |u| is sin(phi) cos(phi) / phi <= 1 (phi the half
#: angle), so the angle is within 4u, the factor angle / |u| within 7u and each r_i within 8u of |r|; SciPy's
#: normalisation of the quaternion that both read adds 2u: 10u per side, 20u for the difference, relative to |r|.
TOL_LOG = 20 * U
#: near pi the vector's sign is a choice (q ~ -q where w ~ 0), so rotations are compared there: the angle of
#: exp(r_c)^T R_ref is at most |r_c - r_true| <= 10u pi (exp is 1-Lipschitz on |r| <= pi) plus what measuring it
#: costs: SciPy's exp of r_c (12u on the quaternion, twice that on the angle) and its product (8u, twice that):
#: 32u + 24u + 16u = 72u.
TOL_ROT = 72 * U

ROTATION_DRIVER = r"""
#include "pds_rotation.h"
void t_exp(const double *r, double *q, int n);
void t_log(const double *q, double *r, int n);
void t_products(const double *a, const double *b, const double *v, double *out, int n);
int t_unit(const double *q, double tol, double *out);
void t_exp(const double *r, double *q, int n)
{
    int i;
    for (i = 0; i < n; ++i) {
        pds_rotvec_exp(r + 3 * i, q + 4 * i);
    }
}
void t_log(const double *q, double *r, int n)
{
    int i;
    for (i = 0; i < n; ++i) {
        pds_quat_log(q + 4 * i, r + 3 * i);
    }
}
/* out row (15): a b, a^T b, a b^T (4 each), R_a v (3) */
void t_products(const double *a, const double *b, const double *v, double *out, int n)
{
    int i;
    for (i = 0; i < n; ++i) {
        pds_qmul(a + 4 * i, b + 4 * i, out + 15 * i);
        pds_qmul_inv_left(a + 4 * i, b + 4 * i, out + 15 * i + 4);
        pds_qmul_inv_right(a + 4 * i, b + 4 * i, out + 15 * i + 8);
        pds_qrotate(a + 4 * i, v + 3 * i, out + 15 * i + 12);
    }
}
int t_unit(const double *q, double tol, double *out)
{
    return pds_quat_unit(q, tol, out);
}
"""


@pytest.fixture(scope="module")
def rotations_c(tmp_path_factory):
    """``pds_rotation.h`` from the package folder, compiled (lint flags) behind batch wrappers."""
    if CC is None:
        pytest.skip("no C compiler (cc) on PATH")
    folder = tmp_path_factory.mktemp("rot")
    (folder / "rot.c").write_text(ROTATION_DRIVER)
    out = subprocess.run([CC, *LINT, "-O2", "-ffp-contract=off", "-fPIC", "-shared", "-I", str(source_folder()),
                          str(folder / "rot.c"), "-o", str(folder / "rot.so"), "-lm"], capture_output=True, text=True)
    assert out.returncode == 0 and not out.stderr, out.stderr
    dll = ctypes.CDLL(str(folder / "rot.so"))
    ptr = np.ctypeslib.ndpointer(np.float64, flags="C_CONTIGUOUS")
    dll.t_exp.argtypes = dll.t_log.argtypes = [ptr, ptr, ctypes.c_int]
    dll.t_products.argtypes = [ptr, ptr, ptr, ptr, ctypes.c_int]
    dll.t_unit.argtypes = [ptr, ctypes.c_double, ptr]

    def exp(r):
        r = np.ascontiguousarray(r, float).reshape(-1, 3)
        q = np.empty((len(r), 4))
        dll.t_exp(r, q, len(r))
        return q

    def log(q):
        q = np.ascontiguousarray(q, float).reshape(-1, 4)
        r = np.empty((len(q), 3))
        dll.t_log(q, r, len(q))
        return r

    def products(a, b, v):
        out = np.empty((len(a), 15))
        dll.t_products(np.ascontiguousarray(a), np.ascontiguousarray(b), np.ascontiguousarray(v), out, len(a))
        return out

    def unit(q, tol):
        out = np.full(4, np.nan)
        return dll.t_unit(np.ascontiguousarray(q, float), tol, out), out

    return exp, log, products, unit


def _angles_and_axes(rng, n):
    """Random axes with angles spread over (0, pi] and the edge cases near 0 and pi (and exactly pi)."""
    special = np.array([1e-170, 1e-12, 1e-8, 1e-4, 2e-4, 1e-3, np.pi - 1e-3, np.pi - 1e-6, np.pi - 1e-9, np.pi])
    angles = np.concatenate([rng.uniform(0, np.pi, n), np.repeat(special, 50)])
    axes = rng.normal(size=(len(angles), 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    return angles, axes


def _same_sign(q, ref):
    """``q`` with each row's sign chosen nearest ``ref`` (q and -q are one rotation)."""
    return q * np.where(np.einsum("ij,ij->i", q, ref) < 0, -1.0, 1.0)[:, None]


def test_c_exp_agrees_with_scipy_from_rotvec(rotations_c, rng):
    exp = rotations_c[0]
    angles, axes = _angles_and_axes(rng, 5000)
    r = angles[:, None] * axes
    ref = Rotation.from_rotvec(r).as_quat()
    q = exp(r)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, rtol=0, atol=8 * U)
    err = np.abs(_same_sign(q, ref) - ref).max(1)
    assert err.max() <= TOL_EXP, (err.max() / U, angles[err.argmax()])
    tiny = exp([[1e-170, -3e-171, 0.0]])[0]  # |r|^2 underflows: the series still gives r / 2
    assert tiny[3] == 1.0 and tiny[0] == 5e-171 and tiny[1] == -1.5e-171


def test_c_log_agrees_with_scipy_as_rotvec(rotations_c, rng):
    log = rotations_c[1]
    angles, axes = _angles_and_axes(rng, 5000)
    rot = Rotation.from_rotvec(angles[:, None] * axes)
    q = rot.as_quat() * np.where(rng.uniform(size=len(angles)) < 0.5, -1.0, 1.0)[:, None]  # either sign
    r = log(q)
    ref = Rotation.from_quat(q).as_rotvec()
    assert np.all(np.linalg.norm(r, axis=1) <= np.pi * (1 + 4 * U))
    # the vectors, where the sign of the axis is not a choice (w clearly away from 0)
    clear = np.abs(q[:, 3]) > 1e-4
    err = np.abs(r - ref).max(1) / angles  # |r| (a norm of 1e-170 would underflow)
    assert err[clear].max() <= TOL_LOG, (err[clear].max() / U, angles[clear][err[clear].argmax()])
    # the rotations, everywhere (near pi the axis's sign may differ and both are right)
    gap = (Rotation.from_rotvec(r).inv() * Rotation.from_quat(q)).magnitude()
    assert gap.max() <= TOL_ROT, (gap.max() / U, angles[gap.argmax()])
    near_pi = angles >= np.pi - 1e-3
    assert near_pi.sum() >= 200 and np.all(np.abs(np.linalg.norm(r[near_pi], axis=1) - angles[near_pi]) <= 20 * U)
    assert np.all(log([[0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.0, -1.0]]) == 0.0)
    np.testing.assert_array_equal(log([[0.0, 1.0, 0.0, 0.0]])[0], [0.0, np.pi, 0.0])  # exactly pi: w = 0


def test_c_quaternion_products_agree_with_scipy(rotations_c, rng):
    """``a b``, ``a^T b``, ``a b^T`` and ``R_a v``: sums of four products of unit entries, each within 4u + u."""
    products = rotations_c[2]
    a, b = Rotation.random(2000, random_state=1), Rotation.random(2000, random_state=2)
    v = rng.normal(size=(2000, 3))
    out = products(a.as_quat(), b.as_quat(), v)
    for cols, ref in ((slice(0, 4), a * b), (slice(4, 8), a.inv() * b), (slice(8, 12), a * b.inv())):
        got = out[:, cols]
        assert np.abs(_same_sign(got, ref.as_quat()) - ref.as_quat()).max() <= 16 * U  # 5u + SciPy's 5u + norm
    # R v: a few roundings of |v|-sized terms on each side
    np.testing.assert_array_less(np.abs(out[:, 12:] - a.apply(v)).max(1), 32 * U * np.linalg.norm(v, axis=1))


def test_c_quaternion_check_refuses_what_python_refuses(rotations_c):
    unit = rotations_c[3]
    code, q = unit([0.0, 0.0, 0.6, 0.8 * (1 + 5e-4)], 1e-3)
    assert code == 0 and abs(np.linalg.norm(q) - 1.0) <= 2 * U
    for bad in ([0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.01], [np.nan, 0, 0, 1], [np.inf, 0, 0, 1],
                [1e200, 1e200, 0, 0]):
        code, q = unit(bad, 1e-3)
        assert code == 1 and np.all(np.isnan(q)), bad


# ------------------------------------------------------------------ the pose export
#: ``pose_velocity``'s ω in C against Python's, per state.  v is ``periodic_ds_velocity``'s (the same code), so
#: it is as close to Python's as the tests above bound.  ω* is the same central difference on the group as the
#: Python law's: the step exp(r + hṙ) exp(r − hṙ)ᵀ, of half-angle h|ṙ| = 1e-5 rad, comes from unit quaternions
#: within 6u each entry (TOL_EXP) through a product of four terms (4u more), so its vector part is within 20u
#: absolutely on each side: 20u / 1e-5 = 2.2e-10 relative to |ω*|, 4.4e-10 for the difference.  The feedback
#: k R e: e is formed by exp (6u), two products (5u each) and log (10u π), within 64u absolutely on each side,
#: so within RTOL relative to k|e| wherever |e| > 64u / RTOL, and within the floor ``k · 64u`` (both sides:
#: 128u) below.  The speed clip multiplies both by bound / |ω|, which shrinks the difference with it.
#: The orientation GP adds the one amplified part.  Both sides sum the same n terms amp2 e_i α_i in the same
#: order, but at plane points p_n that differ in their last bits (NumPy's BLAS forms the frame's product in its
#: own order), and a sum of n terms is within γ = (n + 4) u of its terms' absolute sum S (the recursive-sum bound,
#: plus the term's exp and products): r within γ S_r, ṙ within γ S_J |ṗ_n| on each side, where
#: S_r = amp2 Σ e_i |α_i| and S_J = amp2 Σ e_i |α_i| |X_i − p_n| / ℓ².  Where the GP's weights nearly cancel
#: (S ≫ |r|) this dominates.  A change δr of r moves ω* by at most |δṙ| + |ṙ||δr| / 2 and e by at most (π/2)|δr|
#: (the log's gain, largest at π).  So
#:     |ω_C − ω_py| <= RTOL (|ω*| + k|e|) + 128u k + 2γ (S_J |ṗ_n| + (|ṙ| / 2 + k π / 2) S_r).
#: Relative to |ω| alone no bound holds where ω* and k R e cancel.
POSE_ABS_U = 128


def _gp_sums(gp, p_n, pdot_n):
    """``S_r (n,)`` and ``S_J |ṗ_n| (n,)`` of the bound above (largest over the three outputs), and ``γ``."""
    diff = p_n[:, None, :] - gp.X_[None]  # (n, m, 2)
    ka = gp.amplitude_**2 * np.exp(-0.5 * (diff**2).sum(-1) / gp.length_scale_**2)[..., None] * np.abs(gp.alpha_)
    s_r = ka.sum(1).max(1)
    s_j = (ka * np.linalg.norm(diff, axis=-1)[..., None]).sum(1).max(1) / gp.length_scale_**2
    return s_r, s_j * np.linalg.norm(pdot_n, axis=1), (len(gp.X_) + 4) * U


class CompiledPose:
    """A pose export linked with a batch driver: ``pose(X (n, D), Q (n, 4)) -> v, w, codes, v of velocity``."""

    DRIVER = r"""
int periodic_ds_velocity(const double *x, double *v);
int periodic_ds_pose_velocity(const double *x, const double *q, double *v, double *w);
void batch_pose(const double *X, const double *Q, double *V, double *W, double *V2, int *codes, int n, int d);
void batch_pose(const double *X, const double *Q, double *V, double *W, double *V2, int *codes, int n, int d)
{
    int i;
    for (i = 0; i < n; ++i) {
        codes[i] = periodic_ds_pose_velocity(X + d * i, Q + 4 * i, V + d * i, W + 3 * i);
        periodic_ds_velocity(X + d * i, V2 + d * i);
    }
}
"""

    def __init__(self, system, folder, flags=()):
        src = export_c(system, folder / "pose.c")
        (folder / "driver.c").write_text(self.DRIVER)
        lib = folder / "pose.so"
        out = subprocess.run([CC, *CFLAGS, *flags, "-fPIC", "-shared", str(src), str(folder / "driver.c"), "-o",
                              str(lib), "-lm"], capture_output=True, text=True)
        assert out.returncode == 0 and not out.stderr, out.stderr
        self.dim = system.n_features
        self._dll = ctypes.CDLL(str(lib))
        ptr = np.ctypeslib.ndpointer(np.float64, flags="C_CONTIGUOUS")
        iptr = np.ctypeslib.ndpointer(np.intc, flags="C_CONTIGUOUS")
        self._dll.batch_pose.argtypes = [ptr, ptr, ptr, ptr, ptr, iptr, ctypes.c_int, ctypes.c_int]

    def pose(self, X, Q):
        X = np.ascontiguousarray(X, float).reshape(-1, self.dim)
        Q = np.ascontiguousarray(Q, float).reshape(-1, 4)
        V, W, V2 = np.full_like(X, np.nan), np.full((len(X), 3), np.nan), np.full_like(X, np.nan)
        codes = np.full(len(X), -1, np.intc)
        self._dll.batch_pose(X, Q, V, W, V2, codes, len(X), self.dim)
        return V, W, codes, V2


def _pose_states(system, rng, n=4000):
    """States (loop, box, far, centre, guard) and orientations: the target, then errors up to and near pi."""
    X, labels = _states(system, n, seed=5)
    third = n // 3
    angles = np.concatenate([np.zeros(third), rng.uniform(0, np.pi - 1e-3, third),
                             np.tile([np.pi - 1e-3, np.pi - 1e-6, np.pi - 1e-9], n)[:n - 2 * third]])
    angles = rng.permutation(angles)
    axes = rng.normal(size=(n, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    return X, labels, system.orientation_target(X) * Rotation.from_rotvec(angles[:, None] * axes)


def _pose_system(which, request):
    base = request.getfixturevalue("pose_planar" if which == "planar" else "pose_spatial")
    if which == "tempo":
        return base.with_tempo(1.7)
    if which == "turned":
        return base.transformed(scale=1.3, rotation=Rotation.from_rotvec([0.2, -0.5, 0.9]).as_matrix(),
                                offset=[0.1, 0.0, -0.2])
    return base


@needs_cc
@pytest.mark.parametrize("which", ["spatial", "planar", "tempo", "turned"])
def test_pose_export_agrees_with_pose_velocity(which, request, tmp_path, rng):
    system = _pose_system(which, request)
    assert system.attitude is not None
    X, labels, R = _pose_states(system, rng)
    v, w, codes, v_plain = CompiledPose(system, tmp_path).pose(X, R.as_quat())
    assert np.all(codes == 0)
    np.testing.assert_array_equal(v, v_plain)  # v exactly as periodic_ds_velocity gives it
    v_ref, w_ref = system.pose_velocity(X, R)
    np.testing.assert_array_less(np.abs(v - v_ref).max(1), RTOL * np.linalg.norm(v_ref, axis=1) + 1e-300)
    tracker, k = system.attitude, system.attitude.gain * system.tempo
    p_n = system.normalised_plane(X)
    pdot_n = (v_ref @ system.frame_basis)[:, :2] / system.scale
    w_target = tracker.target_rate(p_n, pdot_n)
    e = tracker.error(p_n, R)
    rdot = np.einsum("nkd,nd->nk", tracker.gp.jacobian(p_n), pdot_n)
    s_r, s_j, gamma = _gp_sums(tracker.gp, p_n, pdot_n)
    bound = (RTOL * (np.linalg.norm(w_target, axis=1) + k * np.linalg.norm(e, axis=1)) + POSE_ABS_U * U * k
             + 2 * gamma * (s_j + (np.linalg.norm(rdot, axis=1) / 2 + k * np.pi / 2) * s_r))
    err = np.abs(w - w_ref).max(1)
    rel = err / np.maximum(np.linalg.norm(w_ref, axis=1), 1e-300)
    assert np.all(err <= bound), (f"worst {np.max(err / bound):.2f} of the bound, in "
                                  f"{sorted(set(labels[err > bound]))}; largest |dw|/|w| {rel.max():.1e}")
    # the draw reaches the law's regimes: a moving target, errors near pi, the speed clip, and states far from
    # the data where the target stands still
    speed = np.linalg.norm(w_ref, axis=1)
    assert np.mean(np.linalg.norm(w_target, axis=1) > 1e-3) > 0.3 and np.mean(np.linalg.norm(e, axis=1) > 3.14) > 0.2
    assert np.any(speed >= tracker.max_angular_speed * system.tempo * (1 - 1e-12))
    assert np.all(speed <= tracker.max_angular_speed * system.tempo * (1 + 1e-12))
    assert np.all(np.linalg.norm(w_target[labels == "guard"], axis=1) == 0.0)


@needs_cc
def test_pose_export_return_codes_and_quaternion_sign(pose_spatial, tmp_path, rng):
    """1 (v, w zeros) for a non-finite x; 2 (v kept, w zeros) for a q Python refuses; q and −q give one ω."""
    c = CompiledPose(pose_spatial, tmp_path)
    x = np.asarray(pose_spatial.demonstrations[0][::40], float)
    q = (pose_spatial.orientation_target(x) * Rotation.from_rotvec(rng.normal(size=(len(x), 3)))).as_quat()
    v, w, codes, v_plain = c.pose(x, q)
    assert np.all(codes == 0) and np.all(np.linalg.norm(w, axis=1) > 0)
    v2, w2, codes2, _ = c.pose(x, -q)
    assert np.all(codes2 == 0)
    np.testing.assert_array_equal(w2, w)  # negation is exact through every product and the log's sign choice
    _, w3, codes3, _ = c.pose(x, q * (1 + 5e-4))  # within QUATERNION_NORM_TOL: normalised, as SciPy does
    assert np.all(codes3 == 0)
    np.testing.assert_allclose(w3, w, rtol=0, atol=1e-12 * np.abs(w).max())
    for bad_q in ([0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.01], [np.nan, 0.0, 0.0, 1.0], [0.0, np.inf, 0.0, 1.0]):
        vb, wb, cb, _ = c.pose(x, np.tile(bad_q, (len(x), 1)))
        assert np.all(cb == 2) and np.all(wb == 0.0), bad_q
        np.testing.assert_array_equal(vb, v_plain)
        with pytest.raises(ValueError):
            pose_spatial.pose_velocity(x[0], bad_q)
    for i in range(3):
        for bad in (np.nan, np.inf, -np.inf):
            xb = x[:1].copy()
            xb[0, i] = bad
            vb, wb, cb, _ = c.pose(xb, q[:1])
            assert cb[0] == 1 and np.all(vb == 0.0) and np.all(wb == 0.0), (i, bad)


def test_a_system_without_orientation_exports_no_pose_function(spatial, pose_spatial):
    """The pose entry point exists only for a pose skill (a link error, not a run-time one, for the others)."""
    text = c_source(spatial)
    assert int(_macro(text, "PERIODIC_DS_POSE")) == 0 and int(_macro(text, "PDS_POSE")) == 0
    assert "int periodic_ds_pose_velocity(" not in c_parameters(spatial) and "pds_at_X[" not in text
    pose = c_source(pose_spatial, prefix="arm")
    assert int(_macro(pose, "ARM_POSE")) == 1 and float(_macro(pose, "ARM_MAX_ANGULAR_SPEED")) == \
        pose_spatial.attitude.max_angular_speed
    assert "int arm_pose_velocity(const double *x, const double *q, double *v, double *w);" in pose
    np.testing.assert_array_equal(_c_array(pose, "pds_at_mean"), pose_spatial.attitude.mean)


@needs_cc
def test_pose_export_links_without_its_pose_function_for_a_plain_skill(spatial, tmp_path):
    export_c(spatial, tmp_path / "plain.c")
    out = subprocess.run([CC, *CFLAGS, "-fPIC", "-shared", str(tmp_path / "plain.c"), "-o", str(tmp_path / "p.so"),
                          "-lm"], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert not hasattr(ctypes.CDLL(str(tmp_path / "p.so")), "periodic_ds_pose_velocity")
