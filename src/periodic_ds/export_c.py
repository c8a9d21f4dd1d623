"""A fitted system as one self-contained C99 file, for a real-time control loop.

:func:`export_c` writes the law of :meth:`periodic_ds.PeriodicSystem.velocity`
(and, for a pose skill, of :meth:`~periodic_ds.PeriodicSystem.pose_velocity`)
as C.  The code is the package's own C, real ``.c``/``.h`` files in
``periodic_ds/_c`` (:func:`source_folder`): the compiled kernel's arithmetic
(:mod:`periodic_ds._runtime_numba`: the energy and its gradient, the GP mean,
the tangential law, the closed-form projection of eqs. 10-11 with its
infeasible branches, the far guard, eq. 16's tracking and the speed clip)
transcribed operation by operation, one state per call, each sum in the
kernel's order, and the pose law's rotations (``pds_rotation.h``).  The
numbers are this module's: :func:`c_parameters` writes the kernel's state
(:attr:`PeriodicSystem.kernel_state`, with the tempo already applied) and the
orientation tracker as the generated header ``periodic_ds_params.h``, whose
``#define`` switches select the parts; :func:`c_source` inlines that header
and the sources at their ``#include`` lines into one file (docs/design.md,
section 2.20, says why one file).  It includes ``<math.h>``, ``<stdint.h>``
and ``<string.h>`` (and, on x86, the compiler's SSE2/AVX2 intrinsics
headers) and links only libm.

Vector paths (SSE2; AVX2 where the file is compiled for it, or, with GCC or
Clang on x86-64, a second copy of the GP and phase sums for AVX2 chosen at
run time by ``__builtin_cpu_supports``) do the scalar code's operations lane
by lane, so every path gives the same doubles; none uses FMA.  The results
equal the compiled kernel's bit for bit for the paper's energy, as far as
both call the same libm; the flow energy's spline couplings are the same
operations as the kernel's (one ``exp`` per coupling), so they agree to
rounding (``tests/test_export_c.py`` bounds the difference by ``1e-9``
relative).

The file's interface (``prefix`` is ``"periodic_ds"`` unless given)::

    #define PERIODIC_DS_DIM        D          /* length of x and v */
    #define PERIODIC_DS_N_TRACKED  D - 2
    #define PERIODIC_DS_MAX_SPEED  ...        /* bound on |v|: system.speed_limit */
    #define PERIODIC_DS_TEMPO      ...        /* system.tempo, already in the law */
    #define PERIODIC_DS_POSE       0 or 1     /* 1: a pose skill */
    int periodic_ds_velocity(const double *x, double *v);
    int periodic_ds_velocity_feasible(const double *x, double *v, int *feasible);
    int periodic_ds_pose_velocity(const double *x, const double *q, double *v, double *w);  /* pose only */

``x (D)`` and ``v (D)`` are in the user's coordinates, as
``system.velocity(x)`` takes and returns them; ``feasible`` (may be NULL)
receives ``system.feasible(x)``.  The calls return 0, or 1 for an ``x`` with
a NaN or infinite entry (``v`` is then zeros and ``*feasible`` 0).
``pose_velocity`` takes the tool orientation ``q (4)``, a unit quaternion
``(x, y, z, w)`` (scalar last, as SciPy's), and gives ``v`` as
``velocity`` does and ``w (3)``, the angular velocity of ``pose_velocity``
(world frame, rad/s); it returns 1 for a non-finite ``x`` (``v`` and ``w``
zeros) and 2 for a ``q`` that is not finite with norm within
``QUATERNION_NORM_TOL`` of 1 (``v`` as ``velocity`` gives it, ``w`` zeros).
A system without an orientation has no ``pose_velocity`` (a link error).  They
allocate nothing, keep no state between calls (so they are reentrant and
thread-safe), and every loop's length is a constant of the file.  The time
per call still varies: far from the data the GP's terms underflow towards
subnormal numbers, which CPUs process slowly.

Numbers are written as ``repr(float)``, the shortest decimal that reads back
as the same double, so the file holds the state exactly.
"""

from __future__ import annotations

import re
from importlib import resources
from pathlib import Path

import numpy as np

from . import _runtime_numba as nb
from . import io
from ._version import __version__
from .datasets._demonstration import QUATERNION_NORM_TOL
from .dynamics._attitude import _FD_ANGLE
from .runtime import RuntimeState

__all__ = ["export_c", "c_source", "c_parameters", "source_folder", "MAIN_SOURCE", "PARAMETERS"]

#: the translation unit of the package's C sources, and the name of the generated header it includes
MAIN_SOURCE = "periodic_ds.c"
PARAMETERS = "periodic_ds_params.h"

_MODES = {"none": 0, "floor": 1, "speed": 2, "phase": 3}
_PREFIX = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")
_PER_LINE = 4


def _lit(v) -> str:
    """``v`` as a C double literal that reads back as the same double; ``ValueError`` if not finite."""
    f = float(v)
    if not np.isfinite(f):
        raise ValueError(f"cannot export a non-finite number ({f}) to C")
    s = repr(f)
    return s if ("." in s or "e" in s) else s + ".0"


def _macro(v) -> str:
    """A double literal for a macro body, parenthesised so that a sign cannot merge with its neighbours."""
    return f"({_lit(v)})"


def _array(name: str, values, shape_note: str) -> str:
    """``static const double name[n] = {...};`` of the flattened ``values`` (``n >= 1``)."""
    flat = np.asarray(values, float).reshape(-1)
    if flat.size == 0:
        raise ValueError(f"{name}: cannot write an empty C array")
    lines = [", ".join(_lit(v) for v in flat[i:i + _PER_LINE]) for i in range(0, flat.size, _PER_LINE)]
    body = ",\n    ".join(lines)
    return f"/* {shape_note} */\nstatic const double {name}[{flat.size}] = {{\n    {body}\n}};\n"


def _define(name: str, value, note: str = "") -> str:
    tail = f"  /* {note} */" if note else ""
    return f"#define {name} {value}{tail}\n"


def _square_blocks_transposed(k) -> np.ndarray:
    """The paper energy's ``(H, H)`` weight matrices ``W2`` and the three ``Wb``, each transposed, in turn."""
    H, E = int(k.width), k.energy
    starts = [int(k.layout[nb.L_W2])] + [int(k.layout[nb.L_WB]) + n * H * H for n in range(3)]
    return np.concatenate([E[s:s + H * H].reshape(H, H).T.reshape(-1) for s in starts])


def _system_of(obj):
    """The fitted system of ``obj``: a ``PeriodicSystem`` or a fitted estimator's ``system_``.

    The system is taken by what it has (``kernel_state``, ``n_features``,
    ``frame_origin``, ``frame_basis``), so that :mod:`periodic_ds.system` can
    call this module without an import cycle.  ``TypeError`` for anything
    else; an estimator that is not fitted raises its ``NotFittedError``.
    """
    if not hasattr(obj, "kernel_state") and callable(getattr(type(obj), "fit", None)):
        obj = obj.system_
    if not (isinstance(getattr(obj, "kernel_state", None), RuntimeState)
            and all(hasattr(obj, n) for n in ("n_features", "frame_origin", "frame_basis"))):
        raise TypeError(f"export_c needs a PeriodicSystem or a fitted estimator, got {type(obj).__name__}")
    return obj



def _constants(system) -> list[tuple[str, object, str]]:
    """The law's ``#define``s ``(name, C value, note)``, read from the kernel's state and the pose tracker."""
    k = system.kernel_state
    S = k.scalars
    flow = k.energy_kind == "flow"
    consts = [
        ("PDS_FLOW", int(flow), "0 the paper's energy (eqs. 1-3), 1 the flow (docs/design.md, section 2.17)"),
        ("PDS_H", int(k.width), "hidden width of the energy's networks (the flow: its splines' intervals)"),
        ("PDS_MODE", _MODES[k.tangential], f'tangential="{k.tangential}": 0 none, 1 floor, 2 speed, 3 phase'),
        ("PDS_ORIENT", _macro(S[nb.ORIENT]), "direction of travel"),
        ("PDS_GAIN", _macro(S[nb.GAIN]), "speed gain"),
        ("PDS_RATE", _macro(S[nb.RATE]), "d of eq. 11 (1/s)"),
        ("PDS_LEVEL", _macro(S[nb.LEVEL]), "c, the level of the loop"),
        ("PDS_VMAX_N", _macro(S[nb.VMAX_N]), "speed bound of the planar law"),
        ("PDS_OFF0", _macro(S[nb.OFF0]), "p_n = (p - offset) / scale"),
        ("PDS_OFF1", _macro(S[nb.OFF1]), ""),
        ("PDS_SCALE", _macro(S[nb.SCALE]), ""),
        ("PDS_VMAX", _macro(S[nb.VMAX]), "speed bound of the whole velocity (user units)"),
        ("PDS_GP_AMP2", _macro(S[nb.GP_AMP2]), "GP of [o_x, o_y, speed]: amplitude^2"),
        ("PDS_GP_LS2", _macro(S[nb.GP_LS2]), "length scale^2"),
        ("PDS_N_GP", len(k.gp_X), "its points"),
        ("PDS_BLOCK", 32, "points per block of the GP and the phase law's segments"),
        ("PDS_TINY", _macro(nb._TINY), "smallest normal double"),
        ("PDS_LN2_HI", _macro(nb._LN2_HI), "exp's argument reduction"),
        ("PDS_LN2_LO", _macro(nb._LN2_LO), ""),
        ("PDS_LOG2E", _macro(nb._LOG2E), ""),
    ]
    if flow:
        consts += [("PDS_N_LAYERS", int(k.n_layers), "couplings of the flow"),
                   ("PDS_PHIC0", _macro(S[nb.PHIC0]), "Phi(x_c)"),
                   ("PDS_PHIC1", _macro(S[nb.PHIC1]), ""),
                   ("PDS_FLOW_BOUND", _macro(S[nb.FLOW_BOUND]), "the splines vary on [-bound, bound]"),
                   ("PDS_FLOW_PAD", nb.PAD, "copies of each end coefficient on both sides of a row"),
                   ("PDS_FLOW_ROW", int(k.width) + 1 + 2 * nb.PAD, "doubles per padded coefficient row"),
                   ("PDS_L_CENTER", 0, "the centre leads the flow's parameters")]
    else:
        consts += [("PDS_ETA", _macro(S[nb.ETA]), "eta of eq. 1"),
                   ("PDS_LN_EPS", _macro(S[nb.LN_EPS]), "LayerNorm eps")]
        consts += [(f"PDS_L_{name.upper() if name != 'beta_ln' else 'BETA'}", int(k.layout[i]),
                    "offset in pds_E" if i == 0 else "")
                   for i, name in enumerate(nb.LAYOUT_BLOCKS)]
    if k.tangential == "phase":
        consts.append(("PDS_N_PHASE", len(k.phase), "nodes of the phase law's loop"))
        consts.append(("PDS_TAN_FADE", int(S[nb.TAN_BAND2] > 0), "1: the phase law's speed fades off its loop"))
        consts.append(("PDS_TAN_BAND2", _macro(S[nb.TAN_BAND2]), "delta^2 of the fade delta^2 / (delta^2 + d^2)"))
    if k.q:
        consts += [("PDS_TR_AMP2", _macro(S[nb.TR_AMP2]), "tracking GP: amplitude^2"),
                   ("PDS_TR_LS2", _macro(S[nb.TR_LS2]), "length scale^2"),
                   ("PDS_N_TRACK", len(k.track_X), "its points"),
                   ("PDS_K_TRACK", _macro(S[nb.K_TRACK]), "k of eq. 16 (1/s)")]
    att = system.attitude
    consts.append(("PDS_POSE", int(att is not None), "1: a pose skill (docs/design.md, section 2.22)"))
    if att is not None:
        gp, tempo = att.gp, float(system.tempo)
        consts += [("PDS_AT_AMP2", _macro(gp.amplitude_**2), "orientation GP r(p_n): amplitude^2"),
                   ("PDS_AT_LS2", _macro(gp.length_scale_**2), "length scale^2"),
                   ("PDS_N_ATT", len(gp.X_), "its points"),
                   ("PDS_K_ATT", _macro(att.gain * tempo), "k of the orientation law (1/s), times the tempo"),
                   ("PDS_W_MAX", _macro(att.max_angular_speed * tempo), "bound on |w| (rad/s), times the tempo"),
                   ("PDS_FD_ANGLE", _macro(_FD_ANGLE), "h |rdot| of the target rate's central difference (rad)"),
                   ("PDS_QUAT_NORM_TOL", _macro(QUATERNION_NORM_TOL), "| |q| - 1 | beyond which q is refused")]
    return consts


def _arrays(system) -> list[tuple[str, np.ndarray, str]]:
    """The law's ``static const double`` arrays ``(name, values, note)``."""
    k = system.kernel_state
    dim, q = system.n_features, k.q
    out = [("pds_E", k.energy, f"energy parameters ({len(k.energy)})")]
    if k.energy_kind != "flow":
        out.append(("pds_WT", _square_blocks_transposed(k),
                    "the energy's square weight matrices, each transposed (column-major)"))
    out += [("pds_gp_X", k.gp_X.T, f"GP inputs as columns (2, {len(k.gp_X)})"),
            ("pds_gp_A", k.gp_alpha, f"GP weights ({len(k.gp_X)}, 3)"),
            ("pds_gp_M", k.gp_y_mean, "GP output means (3)")]
    if k.tangential == "phase":
        out.append(("pds_PH", k.phase, f"phase loop ({len(k.phase)}, 6): node, edge, 1/|edge|^2, node speed"))
    if q:
        out += [("pds_tr_X", k.track_X.T, f"tracking GP inputs as columns (2, {len(k.track_X)})"),
                ("pds_tr_A", k.track_alpha, f"tracking GP weights ({len(k.track_X)}, {q})"),
                ("pds_tr_M", k.track_y_mean, f"tracking GP output means ({q})"),
                ("pds_frame_origin", system.frame_origin, f"frame origin ({dim}), user units"),
                ("pds_frame_basis", system.frame_basis, f"frame basis ({dim}, {dim}), orthonormal")]
    att = system.attitude
    if att is not None:
        n = len(att.gp.X_)
        out += [("pds_at_X", att.gp.X_.T, f"orientation GP inputs as columns (2, {n})"),
                ("pds_at_A", att.gp.alpha_, f"orientation GP weights ({n}, 3)"),
                ("pds_at_M", att.gp.y_mean_, "orientation GP output means (3), rad"),
                ("pds_at_mean", att.mean, "Rbar, the mean orientation: quaternion (x, y, z, w)")]
    return out


def _checked(system, prefix: str):
    system = _system_of(system)
    if not isinstance(prefix, str) or not _PREFIX.match(prefix):
        raise ValueError(f"prefix must be a C identifier, got {prefix!r}")
    return system


def c_parameters(system, *, prefix: str = "periodic_ds") -> str:
    """The generated header ``periodic_ds_params.h`` of ``system``: its interface and every number of its law.

    It holds the interface macros and the entry points' prototypes (module
    docstring), ``PDS_PREFIX``, the law's constants (``#define``) and arrays
    (``static const double``), written as ``repr(float)`` so that each reads
    back as the same double.  With it on the include path,
    :func:`source_folder`'s ``periodic_ds.c`` compiles as it is;
    :func:`c_source` inlines both into one file.  ``prefix`` must be a C
    identifier; ``ValueError`` for a bad prefix or a non-finite number.
    """
    system = _checked(system, prefix)
    k = system.kernel_state
    up = prefix.upper()
    pose = system.attitude is not None
    out = [f"/* {PARAMETERS}: the numbers of one fitted system, generated by periodic-ds {__version__}. */\n",
           "#ifndef PDS_PARAMS_H\n#define PDS_PARAMS_H\n\n/* ---- interface */\n",
           _define(f"{up}_DIM", system.n_features, "length of x and v"),
           _define(f"{up}_N_TRACKED", k.q, "tracked coordinates (eq. 16)"),
           _define(f"{up}_MAX_SPEED", _macro(k.vmax), "bound on |v|, user units per second"),
           _define(f"{up}_TEMPO", _macro(k.tempo), "already applied to every rate of the law"),
           _define(f"{up}_POSE", int(pose), f"1: {prefix}_pose_velocity is defined")]
    if pose:
        out.append(_define(f"{up}_MAX_ANGULAR_SPEED", _macro(system.attitude.max_angular_speed * k.tempo),
                           "bound on |w|, rad per second"))
    out += [f"int {prefix}_velocity(const double *x, double *v);\n",
            f"int {prefix}_velocity_feasible(const double *x, double *v, int *feasible);\n"]
    if pose:
        out.append(f"int {prefix}_pose_velocity(const double *x, const double *q, double *v, double *w);\n")
    out += [_define("PDS_PREFIX", prefix, "names the entry points"),
            _define("PDS_DIM", f"{up}_DIM"), _define("PDS_NQ", f"{up}_N_TRACKED"),
            "\n/* ---- the law's constants (normalised units unless said otherwise) */\n"]
    out += [_define(name, value, note) for name, value, note in _constants(system)]
    out.append("\n/* ---- the law's arrays */\n")
    out += [_array(name, values, note) for name, values, note in _arrays(system)]
    out.append("\n#endif /* PDS_PARAMS_H */\n")
    return "".join(out)


def source_folder():
    """The package's C sources (``periodic_ds.c`` and its headers), an ``importlib.resources`` Traversable."""
    return resources.files(__package__) / "_c"


_LOCAL_INCLUDE = re.compile(r'^#include "([A-Za-z0-9_.]+)"[^\n]*\n', re.M)


def _inline(name: str, params: str, folder) -> str:
    """The text of ``name`` from ``folder`` with each ``#include "..."`` replaced by that file, in place."""
    if name == PARAMETERS:
        return params

    def expand(m):
        return f"/* ---- {m.group(1)} */\n" + _inline(m.group(1), params, folder)

    return _LOCAL_INCLUDE.sub(expand, (folder / name).read_text(encoding="ascii"))


def _banner(system, prefix: str) -> str:
    k = system.kernel_state
    energy = "flow (docs/design.md, section 2.17)" if k.energy_kind == "flow" else "NEUM (eqs. 1-3)"
    pose = system.attitude is not None
    entry = pose_note = ""
    if pose:
        entry = f" *   int {prefix}_pose_velocity(const double *x, const double *q, double *v, double *w);\n"
        pose_note = (" * q is the tool orientation, a unit quaternion (x, y, z, w); w the angular velocity (world\n"
                     " * frame, rad/s); 2 is returned, with w zeros, for a q that is not a finite unit quaternion.\n")
    return f"""/* {prefix}: a periodic dynamical system exported by periodic-ds {__version__}.
 *
 * The law of PeriodicSystem.velocity{" and pose_velocity" if pose else ""} (docs/design.md): energy {energy},
 * tangential="{k.tangential}", {system.n_features} dimensions ({k.q} tracked), tempo {k.tempo!r}, speed bound
 * {k.vmax!r} user units/s.  Self-contained C99, needs libm only:
 *   cc -std=c99 -O2 -c <this file>   (link with -lm)
 *
 *   int {prefix}_velocity(const double *x, double *v);
 *   int {prefix}_velocity_feasible(const double *x, double *v, int *feasible);
{entry} *
 * x and v hold {prefix.upper()}_DIM doubles in the coordinates of the demonstration; the calls return 0, or 1 for
 * an x with a NaN or infinite entry (v{" and w" if pose else ""} then zeros).
{pose_note} * No allocation, no state between calls (reentrant), loops of fixed length.
 * Generated from the package's C sources (periodic_ds/_c) and this system's numbers: do not edit.
 */
"""


def c_source(system, *, prefix: str = "periodic_ds") -> str:
    """The C99 text of ``system``'s law (module docstring): a ``PeriodicSystem`` or a fitted estimator.

    One self-contained file: the package's ``periodic_ds.c`` with its
    headers and :func:`c_parameters` put in place of their ``#include``
    lines.  ``prefix`` names the entry points (``{prefix}_velocity``) and the
    macros (``{PREFIX}_DIM``, ...); it must be a C identifier.
    ``ValueError`` for a bad prefix or a non-finite number in the state.
    """
    system = _checked(system, prefix)
    return _banner(system, prefix) + _inline(MAIN_SOURCE, c_parameters(system, prefix=prefix), source_folder())


def export_c(system, path, *, prefix: str = "periodic_ds") -> Path:
    """Write :func:`c_source` of ``system`` to ``path`` atomically (:func:`periodic_ds.io.atomic_write`).

    Returns the path.  Compile it with ``cc -std=c99 -O2 -c path`` and link
    with ``-lm``; it exposes ``int {prefix}_velocity(const double *x, double *v)``
    and, for a pose skill, ``int {prefix}_pose_velocity(const double *x,
    const double *q, double *v, double *w)`` (module docstring).
    """
    text = c_source(system, prefix=prefix)

    def write(tmp):
        Path(tmp).write_text(text, encoding="ascii")

    return io.atomic_write(path, write)
