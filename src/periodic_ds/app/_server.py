"""The drawing page's web server: :func:`create_app` (FastAPI) and :func:`serve` (uvicorn).

Routes (JSON unless said otherwise; every bad input is a 4xx whose
``detail`` names the problem and the fix):

=====================================  =====================================================
``GET  /``                             the page (``static/index.html``)
``POST /api/fit``                      ``{"points": [[x, y, t_ms], ...], "preset": "quick"}``
                                       → 202 ``{"id": job}``; 422 for a stroke that cannot be fitted
``POST /api/fit-file``                 multipart ``file`` (csv/txt/npy) and ``preset`` → as above
``GET  /api/jobs/{id}``                the job's state: ``queued``, ``fitting`` (with ``stage``),
                                       ``done`` (with ``result``: verify verdict, notes) or ``error``
``GET  /api/models/{id}/scene``        ``?dx=&dy=``: contours, velocity field, loop of the model
                                       moved by ``(dx, dy)`` (:meth:`PeriodicSystem.transformed`)
``POST /api/models/{id}/rollout``      ``{"starts": [[x, y], ...], "offset": [dx, dy]}`` → paths
``GET  /api/models/{id}/download``     ``?dx=&dy=``: the (moved) model as ``.safetensors``
=====================================  =====================================================

Every route but ``/static/*`` needs the server's token (as Jupyter's server
does): the query parameter ``?token=…`` of the start-up URL (the server then
sets it as a cookie, so the page's own requests carry it), the cookie, or an
``Authorization: Bearer …`` header; without it the answer is 401.  A fit
request beyond the queue's room is a 429 with ``Retry-After`` (seconds); one
that arrives while the server stops is a 503.  docs/design.md, section 2.21.
"""

from __future__ import annotations

import hmac
import importlib.util
import secrets
import shutil
import tempfile
import threading
import webbrowser
from contextlib import asynccontextmanager
from pathlib import Path

import numpy as np

from ..errors import DemonstrationError
from ._jobs import FIT_PRESETS, MAX_FIT_SECONDS, MAX_WAITING, VERIFY_SETTINGS, JobManager, QueueFull
from ._scene import DRAWING_BOX, moved, rollouts, scene, view_box
from ._stroke import file_to_demonstration, stroke_to_demonstration

_INSTALL = 'pip install "periodic-ds[app]"'
try:
    from fastapi import Body, FastAPI, File, Form, HTTPException, Query, Request, UploadFile
    from fastapi.responses import FileResponse, HTMLResponse, JSONResponse
    from fastapi.staticfiles import StaticFiles
except ImportError as exc:  # pragma: no cover - depends on the environment
    raise ImportError(f"the drawing page needs FastAPI, uvicorn and python-multipart ({exc}); install them with: "
                      f"{_INSTALL}") from exc
if importlib.util.find_spec("python_multipart") is None and importlib.util.find_spec("multipart") is None:
    raise ImportError(f"the drawing page's CSV upload needs python-multipart; install it with: {_INSTALL}")

__all__ = ["create_app", "serve", "STATIC", "new_token"]

STATIC = Path(__file__).resolve().parent / "static"
MAX_POINTS = 20_000
MAX_STARTS = 64
MAX_UPLOAD = 5_000_000
_SUFFIXES = (".csv", ".txt", ".npy", ".tsv", ".dat")


def _preset(value: str | None) -> str:
    preset = value or "quick"
    if preset not in FIT_PRESETS:
        raise HTTPException(422, f"unknown fit preset {preset!r}: use one of {sorted(FIT_PRESETS)}")
    return preset


def new_token() -> str:
    """A fresh token for the page: 32 random bytes, URL-safe (as Jupyter's server makes one)."""
    return secrets.token_urlsafe(32)


def _cookie_name(request) -> str:
    return f"periodic_ds_token_{request.url.port or 80}"  # cookies ignore the port: one per server


def _token_of(request) -> tuple[str | None, bool]:
    """The token a request carries, and whether it came in the query string (then it is set as a cookie)."""
    query = request.query_params.get("token")
    if query:
        return query, True
    auth = request.headers.get("authorization", "")
    if auth[:7].lower() == "bearer ":
        return auth[7:].strip(), False
    return request.cookies.get(_cookie_name(request)), False


_LOCKED = """<!DOCTYPE html><html lang="en"><meta charset="utf-8"><title>periodic-ds: token needed</title>
<body style="font-family: system-ui, sans-serif; max-width: 40em; margin: 3em auto">
<h1>This page needs its token</h1><p>Open the address that <code>periodic-ds app</code> printed when it started:
it ends in <code>?token=…</code>. (Started with <code>--no-token</code>, the page needs none.)</p></body></html>"""


def create_app(work_dir=None, *, warm_up: bool = True, token: str | None = None, max_waiting: int = MAX_WAITING,
               max_fit_seconds: float = MAX_FIT_SECONDS, task=None):
    """The FastAPI application of the drawing page.

    Parameters
    ----------
    work_dir : path, optional
        Folder for the jobs' files (models, downloads); default a temporary
        folder, removed when the application shuts down.
    warm_up : bool, default True
        Start the fitting worker process at start-up (its imports take a few
        seconds) rather than at the first fit.
    token : str, optional
        The token every request but the static files must carry (query
        ``?token=``, the cookie it sets, or ``Authorization: Bearer``);
        ``None``: no token is asked for (``periodic-ds app --no-token``).
        :func:`serve` makes one with :func:`new_token`.
    max_waiting : int, default 3
        Fits that may wait behind the running one; a fit request beyond is
        answered 429 with ``Retry-After``.
    max_fit_seconds : float, default 600
        Wall-time limit of one fit; a fit that runs longer is stopped and its
        job fails with a message.
    task : callable, optional
        What the worker runs per fit (:func:`periodic_ds.app._jobs.run_fit`);
        for tests.

    Returns
    -------
    fastapi.FastAPI
        Its ``state.jobs`` is the :class:`~periodic_ds.app._jobs.JobManager`
        while the application runs (inside its lifespan).
    """
    own = work_dir is None

    @asynccontextmanager
    async def lifespan(app):
        root = Path(tempfile.mkdtemp(prefix="periodic-ds-app-")) if own else Path(work_dir)
        app.state.jobs = JobManager(root, max_waiting=max_waiting, max_seconds=max_fit_seconds, task=task)
        if warm_up:
            app.state.jobs.warm_up()
        try:
            yield
        finally:
            app.state.jobs.shutdown()
            if own:
                shutil.rmtree(root, ignore_errors=True)

    app = FastAPI(title="periodic-ds: draw a loop", lifespan=lifespan)
    app.mount("/static", StaticFiles(directory=STATIC), name="static")

    @app.middleware("http")
    async def require_token(request: Request, call_next):
        """Every route but the static files needs the token (module docstring)."""
        if token is None or request.url.path.startswith("/static/"):
            return await call_next(request)
        given, in_query = _token_of(request)
        if not (given and hmac.compare_digest(given.encode(), token.encode())):
            if request.url.path.startswith("/api/"):
                return JSONResponse({"detail": "this server needs its token: open the address periodic-ds app "
                                               "printed (it ends in ?token=...), or send Authorization: Bearer "
                                               "<token>"}, status_code=401, headers={"WWW-Authenticate": "Bearer"})
            return HTMLResponse(_LOCKED, status_code=401, headers={"WWW-Authenticate": "Bearer"})
        response = await call_next(request)
        if in_query:
            response.set_cookie(_cookie_name(request), given, httponly=True, samesite="strict")
        return response

    def job_or_404(job_id: str):
        job = app.state.jobs.get(job_id)
        if job is None:
            raise HTTPException(404, f"no fit job {job_id!r} (the server may have been restarted): fit again")
        return job

    def model_or_409(job_id: str):
        job = job_or_404(job_id)
        if job.state != "done":
            raise HTTPException(409, f"job {job_id!r} is {job.state}: wait for the fit to finish"
                                + (f" ({job.error})" if job.error else ""))
        return job

    def submit(demonstration, preset, **kwargs):
        """Queue a fit: 429 with Retry-After when the queue is full, 503 while the server stops."""
        try:
            return app.state.jobs.submit(demonstration, preset, **kwargs)
        except QueueFull as exc:
            raise HTTPException(429, f"the server is busy: {exc}",
                                headers={"Retry-After": str(exc.retry_after)}) from exc
        except RuntimeError as exc:
            raise HTTPException(503, f"the server is stopping ({exc}): start it again",
                                headers={"Retry-After": "10"}) from exc

    def offset_of(dx, dy) -> np.ndarray:
        o = np.array([dx, dy], float)
        if not np.all(np.isfinite(o)):
            raise HTTPException(422, "the offset dx, dy must be finite numbers")
        return o

    @app.get("/", include_in_schema=False)
    def index():
        return FileResponse(STATIC / "index.html", media_type="text/html")

    @app.get("/api/settings")
    def settings():
        """The fit presets, the verify settings and the drawing box (canvas units)."""
        jobs = app.state.jobs
        return {"presets": FIT_PRESETS, "verify": VERIFY_SETTINGS, "drawing_box": DRAWING_BOX,
                "limits": {"max_waiting": jobs.max_waiting, "max_fit_seconds": jobs.max_seconds,
                           "max_points": MAX_POINTS, "max_upload_bytes": MAX_UPLOAD}}

    @app.post("/api/fit", status_code=202)
    def fit_stroke(body: dict = Body(...)):
        """Queue the fit of a drawn stroke: ``points`` (n, 2 or 3: x, y in canvas units, t in ms)."""
        points = body.get("points")
        if not isinstance(points, list) or not points:
            raise HTTPException(422, "the request needs 'points': a list of [x, y, t_ms] of the drawn stroke")
        if len(points) > MAX_POINTS:
            raise HTTPException(422, f"the stroke has {len(points)} points (at most {MAX_POINTS}): draw fewer laps")
        preset = _preset(body.get("preset"))
        try:
            prepared = stroke_to_demonstration(points)
        except DemonstrationError as exc:
            raise HTTPException(422, str(exc)) from exc
        stroke = np.asarray(points, float)[:, :2].tolist()
        job = submit(prepared.demonstration, preset, view=DRAWING_BOX, notes=prepared.notes, stroke=stroke)
        return {"id": job.id, "notes": prepared.notes}

    @app.post("/api/fit-file", status_code=202)
    def fit_file(file: UploadFile = File(...), preset: str = Form("quick")):
        """Queue the fit of an uploaded demonstration file (first two position columns, own units)."""
        preset = _preset(preset)
        name = Path(file.filename or "upload.csv").name
        suffix = Path(name).suffix.lower() or ".csv"
        if suffix not in _SUFFIXES:
            raise HTTPException(422, f"{name!r}: the page reads {', '.join(_SUFFIXES)} files; save the "
                                     "demonstration as a CSV of x, y columns")
        data = file.file.read(MAX_UPLOAD + 1)
        if len(data) > MAX_UPLOAD:
            raise HTTPException(413, f"{name!r} is larger than {MAX_UPLOAD // 1_000_000} MB: upload fewer rows")
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / f"upload{suffix}"
            path.write_bytes(data)
            try:
                prepared = file_to_demonstration(path, name=Path(name).stem)
            except ValueError as exc:  # DemonstrationError is one
                raise HTTPException(422, f"{name}: {exc}") from exc
        pos = prepared.demonstration.positions
        job = submit(prepared.demonstration, preset, view=view_box(pos), notes=prepared.notes, stroke=pos.tolist())
        return {"id": job.id, "notes": prepared.notes}

    @app.get("/api/jobs/{job_id}")
    def job_status(job_id: str):
        """The job's state, for the page's poll."""
        return job_or_404(job_id).status()

    @app.get("/api/models/{job_id}/scene")
    def model_scene(job_id: str, dx: float = Query(0.0), dy: float = Query(0.0)):
        """Contours, field and loop of the fitted model moved by ``(dx, dy)``."""
        job = model_or_409(job_id)
        system = moved(job.model.system_, offset_of(dx, dy))
        return dict(scene(system, job.view), offset=[dx, dy])

    @app.post("/api/models/{job_id}/rollout")
    def model_rollout(job_id: str, body: dict = Body(...)):
        """Rollouts from ``starts`` (m, 2) of the model moved by ``offset`` (2,)."""
        job = model_or_409(job_id)
        starts = body.get("starts")
        if not isinstance(starts, list):
            raise HTTPException(422, "the request needs 'starts': a list of [x, y] start points")
        if len(starts) > MAX_STARTS:
            raise HTTPException(422, f"{len(starts)} start points (at most {MAX_STARTS}): clear some")
        offset = body.get("offset", [0.0, 0.0])
        try:
            o = np.asarray(offset, float)
            if o.shape != (2,):
                raise ValueError(f"the offset must be [dx, dy], got {offset!r}")
            system = moved(job.model.system_, offset_of(*o))
            return dict(rollouts(system, np.asarray(starts, float) if starts else np.zeros((0, 2))),
                        offset=o.tolist())
        except (TypeError, ValueError) as exc:
            raise HTTPException(422, f"bad rollout request: {exc}") from exc

    @app.get("/api/models/{job_id}/download")
    def download(job_id: str, dx: float = Query(0.0), dy: float = Query(0.0)):
        """The fitted model (moved by ``(dx, dy)``) as a ``.safetensors`` file (``PeriodicDS.load`` reads it)."""
        job = model_or_409(job_id)
        o = offset_of(dx, dy)
        model = job.model
        if np.any(o):
            model = _with_system(model, moved(model.system_, o))
        path = model.save(job.folder / f"download-{abs(hash((dx, dy))):x}.safetensors")  # written atomically
        return FileResponse(path, media_type="application/octet-stream", filename="periodic-ds-loop.safetensors")

    return app


def _with_system(model, system):
    """A copy of the fitted estimator ``model`` whose system is ``system`` (same hyperparameters and record)."""
    copy = type(model)(**model.get_params())
    copy.system_ = system
    copy.demonstrations_ = list(system.demonstrations)
    copy.training_ = dict(model.training_)
    return copy


def serve(host: str = "127.0.0.1", port: int = 8000, *, open_browser: bool = True, work_dir=None,
          token: str | None = "", max_waiting: int = MAX_WAITING, max_fit_seconds: float = MAX_FIT_SECONDS) -> None:
    """Run the page with uvicorn until interrupted (Ctrl-C); open it in the browser if asked.

    ``token=""`` (the default) makes a fresh token (:func:`new_token`);
    ``None`` asks for none (``--no-token``).  The printed URL carries it.
    """
    try:
        import uvicorn
    except ImportError as exc:
        raise ImportError(f"the drawing page needs uvicorn; install it with: {_INSTALL}") from exc
    token = new_token() if token == "" else token
    url = f"http://{'127.0.0.1' if host in ('0.0.0.0', '::') else host}:{port}/"
    if token:
        url += f"?token={token}"
    if open_browser:
        threading.Timer(1.5, webbrowser.open, args=(url,)).start()
    print(f"periodic-ds drawing page: {url}  (Ctrl-C to stop)", flush=True)
    if token is None:
        print("  no token (--no-token): anyone who can reach this port can use the page and queue fits", flush=True)
    uvicorn.run(create_app(work_dir, token=token, max_waiting=max_waiting, max_fit_seconds=max_fit_seconds),
                host=host, port=port, log_level="warning")
