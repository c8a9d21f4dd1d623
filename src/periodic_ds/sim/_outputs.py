"""Writing a simulated run to disk, and optional offscreen rendering.

Every file is written to a temporary file in the target folder and moved into
place with ``os.replace`` (:func:`periodic_ds.io.atomic_write`), so an
interrupted run never leaves a half-written file.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..io import atomic_write, write_json
from ..plotting import plot_orientation_error
from ._figures import demonstration_3d, plot_energy, plot_path3d, plot_tracking, tracking_data
from ._panda import _require_mujoco, panda_spec

__all__ = ["TRAJECTORY_KEYS", "write_outputs", "render_frames"]

#: Arrays of ``trajectory.npz`` (``ee_vel``, ``qdot`` and ``tracking_error`` are extras).
TRAJECTORY_KEYS = ("t", "ee_pos", "ee_cmd_vel", "q", "V")


def _save_figure(fig, path, dpi):
    fig.tight_layout()
    return atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=dpi, format="png"))


def _write_npz(path, arrays):
    def write(tmp):
        with open(tmp, "wb") as fh:  # a file object: np.savez would append ".npz" to a name
            np.savez(fh, **arrays)

    return atomic_write(path, write)


def write_outputs(result, outdir, demonstration=None, *, dpi=110, extra_summary=None, orientations=None) -> dict:
    """Write a run's arrays, summary and figures into ``outdir``.

    Parameters
    ----------
    result : SimResult
    outdir : path-like
        Created if missing.
    demonstration : array-like of shape (m, 2) or (m, 3), optional
        For the path-to-demonstration distances and the 3-D figure.
    dpi : int
    extra_summary : dict, optional
        Added to ``summary.json`` under ``"extra"`` (JSON-serialisable).
    orientations : array-like of shape (m, 4), optional
        The demonstrated tool orientation at each row of ``demonstration``
        (scalar-last): the summary and ``orientation.png`` then also measure
        the tool against the recorded orientation nearest in position.

    Returns
    -------
    dict of str to Path
        ``trajectory`` (``trajectory.npz``: ``t (n,)``, ``ee_pos (n, 3)``,
        ``ee_cmd_vel (n, 3)``, ``q (n, 7)``, ``V (n,)``, plus ``ee_vel``,
        ``qdot``, ``tracking_error``; a pose skill's also ``ee_quat (n, 4)`` and
        ``target_quat (n, 4)``), ``summary`` (``summary.json``: the
        :meth:`SimResult.summary`), ``path3d`` (``path3d.png``), ``energy``
        (``energy.png``), ``tracking`` (``tracking.png``) and, for a pose
        skill, ``orientation`` (``orientation.png``: the tool's angle to
        ``R*(x)`` and to the demonstration against time).
    """
    from matplotlib.figure import Figure

    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    files = {}
    arrays = {k: np.asarray(getattr(result, k), float) for k in TRAJECTORY_KEYS}
    arrays.update(ee_vel=result.ee_vel, qdot=result.qdot, tracking_error=result.tracking_error())
    pose = result.target_quat is not None
    if pose:
        arrays.update(ee_quat=np.asarray(result.ee_quat, float), target_quat=np.asarray(result.target_quat, float))
    files["trajectory"] = _write_npz(out / "trajectory.npz", arrays)

    recorded = orientations is not None and demonstration is not None and np.shape(demonstration)[-1] == 3
    summary = result.summary(demonstration, orientations=orientations if recorded else None)
    if extra_summary:
        summary["extra"] = extra_summary
    files["summary"] = write_json(out / "summary.json", summary, allow_nan=False)

    z = result.z_ref if np.isfinite(result.z_ref) else float(np.mean(result.ee_pos[:, 2]))
    demo3 = None if demonstration is None else demonstration_3d(demonstration, z)
    fig = Figure(figsize=(6, 5))
    plot_path3d(fig.add_subplot(projection="3d"), result.ee_pos, demo3)
    files["path3d"] = _save_figure(fig, out / "path3d.png", dpi)

    fig = Figure(figsize=(6, 3.5))
    plot_energy(fig.add_subplot(), result.t, result.V, result.level)
    files["energy"] = _save_figure(fig, out / "energy.png", dpi)

    fig = Figure(figsize=(6, 3.5))
    plot_tracking(fig.add_subplot(), *tracking_data(result))
    files["tracking"] = _save_figure(fig, out / "tracking.png", dpi)

    if pose:
        series = {"to the model's target R*(x)": result.orientation_error_deg()}
        if recorded:
            series["to the demonstrated orientation nearest in position"] = result.orientation_error_deg(
                orientations, demonstration)
        fig = Figure(figsize=(6.5, 3.8))
        plot_orientation_error(fig.add_subplot(), result.t, series, title="tool orientation on the simulated arm")
        files["orientation"] = _save_figure(fig, out / "orientation.png", dpi)
    return files


def render_frames(result, outdir, *, n_frames=6, width=320, height=240, mj_model=None, video=True,
                  fps=30) -> dict:
    """Render the run offscreen: a strip of frames, and an mp4 if possible.

    Needs an OpenGL context without a display: set ``MUJOCO_GL=egl`` (or
    ``osmesa``) before :mod:`mujoco` is first imported.  The simulation itself
    never needs this.

    Parameters
    ----------
    result : SimResult
    outdir : path-like
    n_frames : int
        Frames in ``frames.png``, evenly spaced in time.
    width, height : int
        Pixels per frame.
    mj_model : mujoco.MjModel, optional
        A model with the same joints as the simulated one (default: the Panda
        with a floor and a light added for rendering).
    video : bool
        Also write ``run.mp4`` at ``fps`` when ``imageio`` and
        ``imageio-ffmpeg`` are installed (skipped silently otherwise).
    fps : int

    Returns
    -------
    dict of str to Path
        ``frames`` and, when written, ``video``.

    Raises
    ------
    RuntimeError
        No offscreen OpenGL context could be made.
    """
    mujoco = _require_mujoco()
    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    if mj_model is None:
        spec = panda_spec()
        spec.worldbody.add_light(pos=[0.5, -0.5, 2.0], dir=[-0.2, 0.2, -1.0])
        spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[1.5, 1.5, 0.05], rgba=[0.85, 0.85, 0.8, 1],
                                contype=0, conaffinity=0)
        import warnings

        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*texture coordinate.*")
            mj_model = spec.compile()
    data = mujoco.MjData(mj_model)
    try:
        renderer = mujoco.Renderer(mj_model, height=int(height), width=int(width))
    except Exception as exc:  # noqa: BLE001 - the GL back end raises many kinds
        raise RuntimeError(f"offscreen rendering unavailable ({exc}); set MUJOCO_GL=egl or osmesa before "
                           f"importing mujoco (MUJOCO_GL is {os.environ.get('MUJOCO_GL')!r})") from exc
    cam = mujoco.MjvCamera()
    cam.lookat[:] = [0.3, 0.0, 0.4]
    cam.distance, cam.azimuth, cam.elevation = 1.3, 150.0, -20.0
    trace = result.ee_pos[:: max(1, len(result.ee_pos) // 300)]

    def frame(i):
        data.qpos[:] = result.q[i]
        mujoco.mj_forward(mj_model, data)
        renderer.update_scene(data, camera=cam)
        scene = renderer.scene
        for p in trace:
            if scene.ngeom >= scene.maxgeom:
                break
            mujoco.mjv_initGeom(scene.geoms[scene.ngeom], mujoco.mjtGeom.mjGEOM_SPHERE,
                                np.array([0.004, 0, 0]), p, np.eye(3).ravel(), np.array([1, 0.2, 0.1, 1], np.float32))
            scene.ngeom += 1
        return renderer.render().copy()

    try:
        idx = np.linspace(0, len(result.t) - 1, int(n_frames)).round().astype(int)
        strip = np.concatenate([frame(i) for i in idx], axis=1)
        from matplotlib.image import imsave

        files = {"frames": atomic_write(out / "frames.png", lambda tmp: imsave(tmp, strip, format="png"))}
        if video:
            try:
                import imageio.v2 as imageio
                import imageio_ffmpeg  # noqa: F401
            except ImportError:
                return files
            step = max(1, int(round(1.0 / (fps * (result.t[1] - result.t[0]))))) if len(result.t) > 1 else 1

            def write(tmp):
                with imageio.get_writer(tmp, format="FFMPEG", fps=fps, output_params=["-f", "mp4"]) as w:
                    for i in range(0, len(result.t), step):
                        w.append_data(frame(i))

            files["video"] = atomic_write(out / "run.mp4", write)
        return files
    finally:
        renderer.close()
