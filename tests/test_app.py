"""The drawing page (``periodic_ds.app``): the stroke rule, the API, and the page itself in headless Chromium.

The API tests use FastAPI's TestClient (no fit) and httpx against a uvicorn
server on a free port (one quick fit, shared); the browser test draws a loop
with Selenium pointer actions on the page's canvas, waits for its fit, drops a
start point, drags the skill and downloads the model.  Only the browser tests
are skipped, and only when chromium or chromedriver is missing (``.ci/run``
installs both).  Every server here asks for a token, as ``periodic-ds app``
does.

The hostile-world tests: the token on every route; the queue's bound (429
with Retry-After, told on the page); the wall-time limit; a worker killed
mid-fit; a load test of 40 fit requests from 8 clients at once against the
real ``periodic-ds app`` command on loopback (bounded: 40 requests, a 60 s
budget), which is then stopped with Ctrl-C in the middle of a fit and must
leave no process and no semaphore behind.  The queue tests run stand-in fits
(``tests/_app_tasks.py``) that burn no CPU.
"""

from __future__ import annotations

import contextlib
import glob
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx
import numpy as np
import pytest
import torch
import uvicorn
from fastapi.testclient import TestClient

from periodic_ds import PeriodicDS, PeriodicSystem
from periodic_ds.app import create_app, file_to_demonstration, stroke_to_demonstration
from periodic_ds.errors import DemonstrationError
from periodic_ds.verify import CHECKS

torch.set_num_threads(1)
FIT_TIMEOUT = 240  # s: a first run in CI also compiles the numba kernels inside the worker
TOKEN = "test-token-" + "x" * 20
AUTH = {"Authorization": f"Bearer {TOKEN}"}


def kidney(theta, center=(0.5, 0.5), size=0.3):
    """A concave closed curve in canvas units: ``(n,) -> (n, 2)``."""
    r = size * (1 + 0.25 * np.cos(2 * theta) + 0.1 * np.sin(3 * theta))
    return np.column_stack([center[0] + r * np.cos(theta), center[1] + 0.8 * r * np.sin(theta)])


def stroke(laps=1.0, n_per_lap=120, lap_ms=1500.0, start=0.0):
    """Points ``[x, y, t_ms]`` of ``laps`` laps of :func:`kidney`, as the page sends them."""
    n = int(round(laps * n_per_lap)) + 1
    theta = start + np.linspace(0, 2 * np.pi * laps, n)
    return np.column_stack([kidney(theta), np.linspace(0, lap_ms * laps, n)])


def distance_to_kidney(points):
    """Distance of each point ``(m, 2)`` to a dense sampling of the curve."""
    dense = kidney(np.linspace(0, 2 * np.pi, 20000))
    return np.min(np.linalg.norm(points[:, None, :] - dense[None], axis=-1), axis=1)


# ----------------------------------------------------------------------------- the stroke rule


def test_one_lap_is_resampled_evenly_and_repeated():
    prep = stroke_to_demonstration(stroke(1.0, lap_ms=1500.0))
    pos = prep.demonstration.positions
    assert prep.drawn_laps == 1 and prep.n_laps == 3 and pos.shape == (300, 2)
    assert prep.period == pytest.approx(1.5)  # the drawn lap time
    assert prep.demonstration.dt == pytest.approx(1.5 / 100)
    assert np.allclose(pos[:100], pos[100:200]) and np.allclose(pos[:100], pos[200:])
    steps = np.linalg.norm(np.diff(pos[:100], axis=0), axis=1)
    assert steps.std() / steps.mean() < 0.05  # evenly spaced by arc length
    assert distance_to_kidney(pos).max() < 2e-3  # on the drawn curve


def test_several_laps_are_cut_after_the_last_return():
    prep = stroke_to_demonstration(stroke(2.6, lap_ms=2000.0, start=0.4))
    assert prep.drawn_laps == 2 and prep.n_laps == 2
    assert prep.demonstration.positions.shape == (200, 2)
    assert prep.period == pytest.approx(2.0, rel=0.03)
    assert distance_to_kidney(prep.demonstration.positions).max() < 2e-3


def test_lap_time_is_clipped_and_missing_times_assumed():
    fast = stroke_to_demonstration(stroke(1.0, lap_ms=200.0))
    assert fast.period == 1.0 and any("clipped" in n for n in fast.notes)
    untimed = stroke_to_demonstration(stroke(1.0)[:, :2])
    assert untimed.period == 2.0 and any("no time stamps" in n for n in untimed.notes)


@pytest.mark.parametrize("points, words", [
    (stroke(0.7), ["does not close", "end the stroke where you started"]),
    (np.column_stack([np.linspace(0.1, 0.9, 60), np.full(60, 0.5)]), ["does not close"]),
    (np.column_stack([np.r_[np.linspace(0.1, 0.9, 30), np.linspace(0.9, 0.1, 30)], np.full(60, 0.5)]),
     ["straight line", "simple closed loop"]),
    (np.column_stack([0.5 + 0.3 * np.sin(t := np.linspace(0, 4 * np.pi, 241) + 0.3), 0.5 + 0.3 * np.sin(2 * t)]),
     ["crosses itself", "must not cross itself"]),
    (np.column_stack([0.5 + 0.3 * np.sin(t := np.linspace(0, 4 * np.pi, 241)), 0.5 + 0.3 * np.sin(2 * t)]),
     ["one way in some laps", "same way each lap"]),
    (stroke(1.0)[:5], ["only 5 points", "draw a bigger loop"]),
    (np.full((40, 2), 0.5), ["does not move"]),
])
def test_bad_strokes_are_refused_naming_the_fix(points, words):
    with pytest.raises(DemonstrationError) as info:
        stroke_to_demonstration(points)
    for w in words:
        assert w in str(info.value)


def test_a_file_keeps_its_units_and_its_time_stamps(tmp_path):
    theta = np.linspace(0, 2 * np.pi * 3, 361)
    xy = 100 + 50 * (kidney(theta) - 0.5)  # millimetres, say, about (100, 100)
    path = tmp_path / "loop.csv"
    path.write_text("t,x,y\n" + "\n".join(f"{t:.4f},{x:.6f},{y:.6f}" for t, (x, y) in
                                         zip(np.linspace(0, 12, 361), xy)))
    prep = file_to_demonstration(path)
    assert prep.drawn_laps == 3 and prep.demonstration.positions.shape == (300, 2)
    assert prep.period == pytest.approx(4.0, rel=0.02)  # 12 s for three laps: from the file's time column
    assert distance_to_kidney((prep.demonstration.positions - 100) / 50 + 0.5).max() < 2e-3


def test_the_command_names_the_extra_when_fastapi_is_missing(monkeypatch):
    from typer.testing import CliRunner

    from periodic_ds.cli import app

    for name in [m for m in sys.modules if m == "periodic_ds.app" or m.startswith("periodic_ds.app.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "fastapi", None)  # as if not installed
    result = CliRunner().invoke(app, ["app", "--no-open"])
    assert result.exit_code == 2
    assert 'pip install "periodic-ds[app]"' in result.output


# ----------------------------------------------------------------------------- API: bad input (no fit)


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    with TestClient(create_app(tmp_path_factory.mktemp("jobs"), warm_up=False, token=TOKEN), headers=AUTH) as c:
        yield c


def test_the_page_and_its_files_are_served(client):
    page = client.get("/")
    assert page.status_code == 200 and "<canvas" in page.text and "/static/app.js" in page.text
    for name in ("app.js", "style.css"):
        assert client.get(f"/static/{name}").status_code == 200


@pytest.mark.parametrize("body, status, words", [
    ({"points": stroke(0.7).tolist()}, 422, ["does not close"]),
    ({"points": []}, 422, ["'points'"]),
    ({"strokes": [[0, 0]]}, 422, ["'points'"]),
    ({"points": [["a", "b"]] * 30}, 422, ["[x, y]"]),
    ({"points": [[0.1, 0.2, 3.0, 4.0]] * 30}, 422, ["[x, y] or [x, y, t]"]),
    ({"points": stroke(1.0).tolist(), "preset": "fastest"}, 422, ["unknown fit preset", "quick"]),
])
def test_bad_fit_requests_get_a_4xx_naming_the_problem(client, body, status, words):
    r = client.post("/api/fit", json=body)
    assert r.status_code == status
    for w in words:
        assert w in r.json()["detail"]


def test_bad_uploads_get_a_4xx_naming_the_problem(client):
    r = client.post("/api/fit-file", files={"file": ("loop.xlsx", b"PK\x03\x04", "application/octet-stream")})
    assert r.status_code == 422 and "CSV" in r.json()["detail"]
    r = client.post("/api/fit-file", files={"file": ("loop.csv", b"x,y\n1,2\nfoo,bar\n" * 20, "text/csv")})
    assert r.status_code == 422 and "loop.csv" in r.json()["detail"]
    arc = "\n".join(f"{x},{y}" for x, y in stroke(0.6)[:, :2])
    r = client.post("/api/fit-file", files={"file": ("arc.csv", arc.encode(), "text/csv")})
    assert r.status_code == 422 and "does not close" in r.json()["detail"]


def test_unknown_jobs_and_models_are_404(client):
    assert client.get("/api/jobs/nope").status_code == 404
    assert client.get("/api/models/nope/scene").status_code == 404
    assert client.post("/api/models/nope/rollout", json={"starts": [[0, 0]]}).status_code == 404
    assert "fit again" in client.get("/api/models/nope/download").json()["detail"]


# ----------------------------------------------------------------------------- a live server and one fit


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    """The app under uvicorn on a free port, in a thread: its base URL."""
    with _uvicorn(create_app(tmp_path_factory.mktemp("live"), token=TOKEN)) as url:
        yield url


@contextlib.contextmanager
def _uvicorn(application):
    """``application`` served by uvicorn on a free loopback port, in a thread: its base URL."""
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    sock.close()
    srv = uvicorn.Server(uvicorn.Config(application, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=srv.run, daemon=True)
    thread.start()
    t0 = time.monotonic()
    while not srv.started:
        assert time.monotonic() - t0 < 30 and thread.is_alive(), "uvicorn did not start"
        time.sleep(0.05)
    try:
        yield f"http://127.0.0.1:{port}"
    finally:
        srv.should_exit = True
        thread.join(30)


def wait_for_job(http, job_id):
    states, t0 = [], time.monotonic()
    while time.monotonic() - t0 < FIT_TIMEOUT:
        status = http.get(f"/api/jobs/{job_id}").json()
        states.append((status["state"], status.get("stage")))
        if status["state"] in ("done", "error"):
            return status, states
        time.sleep(0.5)
    raise AssertionError(f"the fit did not finish in {FIT_TIMEOUT} s: {states[-3:]}")


@pytest.fixture(scope="module")
def fitted(server):
    with httpx.Client(base_url=server, timeout=60, headers=AUTH) as http:
        r = http.post("/api/fit", json={"points": stroke(1.0).tolist(), "preset": "quick"})
        assert r.status_code == 202, r.text
        status, states = wait_for_job(http, r.json()["id"])
        yield http, status, states


def test_a_fit_job_runs_to_completion_with_the_verify_verdict(fitted):
    _, status, states = fitted
    assert status["state"] == "done", status.get("error")
    assert any(s == "fitting" and stage for s, stage in states)  # the page had a stage to show meanwhile
    report = status["result"]["verify"]
    assert [c["name"] for c in report["checks"]] == list(CHECKS)
    assert report["verdict"].startswith("PASSED" if report["passed"] else "FAILED")
    assert status["result"]["period"] == pytest.approx(1.5, rel=0.05)  # the drawn lap time
    assert status["preset"] == "quick" and status["notes"]


def test_the_download_loads_back_and_its_velocity_is_the_scene_field(fitted, tmp_path):
    http, status, _ = fitted
    job = status["result"]["model"]
    scene = http.get(f"/api/models/{job}/scene").json()
    r = http.get(f"/api/models/{job}/download")
    assert r.status_code == 200 and "safetensors" in r.headers["content-disposition"]
    path = tmp_path / "loop.safetensors"
    path.write_bytes(r.content)
    model, system = PeriodicDS.load(path), PeriodicSystem.load(path)
    pts, vel = np.array(scene["field"]["points"]), np.array(scene["field"]["velocity"])
    assert pts.shape == (21 * 21, 2) and np.abs(vel).max() > 0
    np.testing.assert_allclose(model.velocity(pts), vel, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(system.velocity(pts), vel, rtol=1e-9, atol=1e-12)
    assert model.get_params()["n_init"] == 2  # the quick preset's hyperparameters are in the file
    assert distance_to_kidney(model.demonstrations_[0]).max() < 2e-3  # learned from the drawn curve
    loop = [c for c in scene["contours"] if c["relative"] == 1.0][0]["lines"]
    assert len(loop) >= 1 and distance_to_kidney(np.array(max(loop, key=len))).mean() < 0.03


def test_drag_is_the_transformed_system_the_same_rollouts_shifted(fitted, tmp_path):
    http, status, _ = fitted
    job = status["result"]["model"]
    starts, offset = np.array([[0.1, 0.1], [0.5, 0.52], [0.95, 0.7]]), np.array([0.12, -0.07])
    t0 = time.monotonic()
    here = http.post(f"/api/models/{job}/rollout", json={"starts": starts.tolist(), "offset": [0, 0]}).json()
    there = http.post(f"/api/models/{job}/rollout",
                      json={"starts": (starts + offset).tolist(), "offset": offset.tolist()}).json()
    moved_scene = http.get(f"/api/models/{job}/scene", params={"dx": offset[0], "dy": offset[1]}).json()
    assert time.monotonic() - t0 < 10  # no refit: a few batched evaluations
    a, b = np.array(here["paths"]), np.array(there["paths"])
    assert a.shape == b.shape and a.shape[0] == 3 and a.shape[1] > 100
    np.testing.assert_allclose(b, a + offset, atol=1e-9)
    assert np.ptp(a[:, -50:], axis=1).max() > 0.1  # the rollouts still go round at the end
    base = http.get(f"/api/models/{job}/scene").json()
    np.testing.assert_allclose(moved_scene["demonstration"], np.array(base["demonstration"]) + offset, atol=1e-12)
    np.testing.assert_allclose(moved_scene["center"], np.array(base["center"]) + offset, atol=1e-12)
    files = []
    for dx, dy in ((0.0, 0.0), offset):
        path = tmp_path / f"m{len(files)}.safetensors"
        path.write_bytes(http.get(f"/api/models/{job}/download", params={"dx": dx, "dy": dy}).content)
        files.append(PeriodicDS.load(path))
    x = np.array(base["field"]["points"])
    np.testing.assert_allclose(files[1].velocity(x + offset), files[0].velocity(x), rtol=1e-9, atol=1e-12)


def test_rollout_requests_are_checked(fitted):
    http, status, _ = fitted
    job = status["result"]["model"]
    for body, words in (({"starts": [[0.1]]}, "[x, y]"), ({"starts": [[0, 0]], "offset": [1]}, "[dx, dy]"),
                        ({"starts": [[0, 0]] * 100}, "at most"), ({}, "'starts'")):
        r = http.post(f"/api/models/{job}/rollout", json=body)
        assert r.status_code == 422 and words in r.json()["detail"], (body, r.text)


# ----------------------------------------------------------------------------- the page in headless Chromium


def _chromium():
    binary = next((shutil.which(b) for b in ("chromium", "chromium-browser", "google-chrome") if shutil.which(b)),
                  None)
    return binary, shutil.which("chromedriver")


@pytest.fixture(scope="module")
def browser():
    binary, driver_path = _chromium()
    if binary is None or driver_path is None:
        pytest.skip("the browser test needs chromium and chromedriver (Debian: apt-get install chromium "
                    "chromium-driver; .ci/run installs them)")
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = binary
    for arg in ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                "--disable-background-networking", "--disable-component-update", "--disable-sync",
                "--window-size=1300,1000"):
        opts.add_argument(arg)
    profile = tempfile.mkdtemp(prefix="periodic-ds-chromium-")
    opts.add_argument(f"--user-data-dir={profile}")
    driver = webdriver.Chrome(service=Service(driver_path), options=opts)
    try:
        yield driver
    finally:
        driver.quit()
        shutil.rmtree(profile, ignore_errors=True)


def _draw(driver, canvas, xy, step_ms=25):
    """Press, move through ``xy`` (CSS px from the canvas centre) and release: the page's own pointer input."""
    from selenium.webdriver.common.actions.action_builder import ActionBuilder

    actions = ActionBuilder(driver, duration=step_ms)
    actions.pointer_action.move_to(canvas, int(xy[0][0]), int(xy[0][1]))
    actions.pointer_action.pointer_down()
    for x, y in xy[1:]:
        actions.pointer_action.move_to(canvas, int(x), int(y))
    actions.pointer_action.pointer_up()
    actions.perform()


def _wait(predicate, timeout, what):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        value = predicate()
        if value:
            return value
        time.sleep(0.25)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def _download(url, tmp_path, name):
    path = tmp_path / name
    path.write_bytes(httpx.get(url, timeout=60, headers=AUTH).raise_for_status().content)
    return PeriodicDS.load(path)


def test_the_page_draws_fits_animates_drags_and_downloads(server, browser, tmp_path):
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By

    d = browser
    d.get(server + f"/?token={TOKEN}")  # as the printed start-up URL; the page's own requests then carry the cookie
    canvas = d.find_element(By.ID, "plot")
    data = lambda key: canvas.get_attribute(f"data-{key}")
    w = canvas.rect["width"]

    # an open stroke: refused, with the fix named on the page
    theta = np.linspace(0, 1.2 * np.pi, 30)
    _draw(d, canvas, np.column_stack([0.3 * w * np.cos(theta), -0.3 * w * np.sin(theta)]), step_ms=10)
    _wait(lambda: data("state") == "error", 30, "the refusal of an open stroke")
    assert "does not close" in d.find_element(By.ID, "error").text
    assert "end the stroke where you started" in d.find_element(By.ID, "error").text

    # one lap of a concave loop, then the fit
    theta = np.linspace(0, 2 * np.pi, 61)
    loop = kidney(theta, center=(0, 0), size=0.32 * w) * [1, -1]  # CSS px about the centre, y down
    _draw(d, canvas, loop)
    assert int(data("stroke-points")) >= 40
    _wait(lambda: data("state") in ("done", "error"), FIT_TIMEOUT, "the fit")
    assert data("state") == "done", d.find_element(By.ID, "error").text
    assert int(data("contours")) >= 6 and int(data("arrows")) >= 100 and int(data("loop-points")) == 300
    red = d.execute_script("""
        const c = document.getElementById('plot'), px = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
        let n = 0; for (let i = 0; i < px.length; i += 4) if (px[i] > 170 && px[i + 1] < 80 && px[i + 2] < 80) n++;
        return n;""")
    assert red > 300  # the level set V = c is drawn
    assert d.find_element(By.ID, "verdict").text.rstrip(")").endswith("checks")
    assert len(d.find_elements(By.CSS_SELECTOR, "#verify tbody tr")) == len(CHECKS)

    # a start point (mode chosen by the page after the fit): a rollout appears and moves
    assert d.find_element(By.CSS_SELECTOR, 'input[name="mode"][value="start"]').is_selected()
    ActionChains(d).move_to_element_with_offset(canvas, int(0.35 * w), int(0.35 * w)).click().perform()
    _wait(lambda: data("rollouts") == "1", 20, "the rollout")
    n1 = int(data("rollout-points"))
    time.sleep(1.0)
    n2 = int(data("rollout-points"))
    assert 0 < n1 < n2  # animated in real time

    href = d.find_element(By.ID, "download").get_attribute("href")
    first = _download(href, tmp_path, "drawn.safetensors")
    demo = first.demonstrations_[0]
    assert demo.shape == (300, 2) and np.all((demo > 0) & (demo < 1))  # canvas units: inside the 0..1 box

    # drag the skill 60 px right and 30 px up: the offset is set at once, the download is the moved system
    d.find_element(By.CSS_SELECTOR, 'input[name="mode"][value="drag"]').click()
    ActionChains(d).move_to_element(canvas).click_and_hold().move_by_offset(60, -30).release().perform()
    dx, dy = map(float, data("offset").split(","))
    assert dx > 0 and dy > 0 and dx / dy == pytest.approx(2.0, rel=0.05)
    _wait(lambda: "dx=" in (h := d.find_element(By.ID, "download").get_attribute("href")) and h != href, 10,
          "the moved download link")
    moved = _download(d.find_element(By.ID, "download").get_attribute("href"), tmp_path, "moved.safetensors")
    np.testing.assert_allclose(moved.demonstrations_[0], demo + [dx, dy], atol=1e-9)
    x = demo[::30]
    np.testing.assert_allclose(moved.velocity(x + [dx, dy]), first.velocity(x), rtol=1e-9, atol=1e-12)
    _wait(lambda: data("rollouts") == "1" and int(data("rollout-points")) > 0, 20, "the rollout after the drag")
    shot = os.environ.get("PERIODIC_DS_APP_SCREENSHOT")
    if shot:
        d.save_screenshot(str(Path(shot)))


# ----------------------------------------------------------------------------- a hostile world: token, queue, limits


def test_every_route_but_the_static_files_needs_the_token(tmp_path):
    with TestClient(create_app(tmp_path, warm_up=False, token=TOKEN)) as c:
        for path in ("/", "/api/settings", "/api/jobs/nope", "/api/models/nope/download"):
            r = c.get(path)
            assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer", path
        assert "?token=" in c.get("/").text and "token" in c.get("/api/settings").json()["detail"]
        assert c.post("/api/fit", json={"points": stroke(1.0).tolist()}).status_code == 401  # before any parsing
        assert c.get("/static/app.js").status_code == 200
        assert c.get("/api/settings", headers={"Authorization": "Bearer wrong"}).status_code == 401
        assert c.get("/api/settings", params={"token": TOKEN[:-1]}).status_code == 401
        assert c.get("/api/settings", headers=AUTH).status_code == 200
        r = c.get("/", params={"token": TOKEN})  # the printed URL: the page, and the token kept as a cookie
        assert r.status_code == 200 and "<canvas" in r.text
        cookie = r.cookies.get(f"periodic_ds_token_{r.url.port or 80}")
        assert cookie == TOKEN and "httponly" in r.headers["set-cookie"].lower()
        assert c.get("/api/settings").status_code == 200  # the page's own requests: the cookie alone
    with TestClient(create_app(tmp_path / "open", warm_up=False, token=None)) as c:  # --no-token
        assert c.get("/api/settings").status_code == 200


@pytest.fixture
def stand_in_model(small_model, tmp_path, monkeypatch):
    """What the stand-in fit (``_app_tasks.copy_model``) hands back, named in the worker's environment."""
    import _app_tasks

    monkeypatch.setenv(_app_tasks.MODEL_ENV, str(small_model.save(tmp_path / "stand-in.safetensors")))
    return _app_tasks


def _demo():
    return stroke_to_demonstration(stroke(1.0)).demonstration


def _until(predicate, timeout, what):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if predicate():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def _gone(pid: int) -> bool:
    """Whether no process of that id runs (a zombie counts as gone: it runs nothing)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return True
    return state in ("Z", "X")


@pytest.mark.skipif(sys.platform != "linux", reason="reads /proc")
def test_the_queue_is_bounded_a_killed_worker_fails_only_its_job_and_the_next_fit_runs(stand_in_model, tmp_path):
    from periodic_ds.app._jobs import JobManager, QueueFull

    tasks = stand_in_model
    jobs = JobManager(tmp_path / "a", max_waiting=2, task=tasks.sleep)
    try:
        first = jobs.submit(_demo(), "quick", view=[[0, 1], [0, 1]])
        _until(lambda: first.status()["stage"] == "sleeping", 60, "the first fit to run in the worker")
        waiting = [jobs.submit(_demo(), "quick", view=[[0, 1], [0, 1]]) for _ in range(2)]
        with pytest.raises(QueueFull, match="2 fit.* already waiting") as info:
            jobs.submit(_demo(), "quick", view=[[0, 1], [0, 1]])
        assert info.value.retry_after >= 1
        pid = jobs.worker_pid
        os.kill(pid, signal.SIGKILL)  # the worker dies mid-fit (out of memory, say)
        _until(lambda: first.state == "error", 30, "the killed fit's job to fail")
        assert "stopped unexpectedly (killed by signal 9" in first.error and "try again" in first.error
        _until(lambda: waiting[0].status()["stage"] == "sleeping" and jobs.worker_pid not in (None, pid), 60,
               "the next fit, in a new worker")
        assert waiting[1].state == "queued"
    finally:
        jobs.shutdown()
    assert _gone(pid) and all(_gone(p) for p in [jobs.worker_pid] if p)
    assert waiting[0].state == waiting[1].state == "error"
    assert "cancelled" in waiting[0].error and "stopped before this fit ran" in waiting[1].error

    jobs = JobManager(tmp_path / "b", task=tasks.copy_model)  # and a fit after a crash succeeds
    try:
        done = jobs.submit(_demo(), "quick", view=[[0, 1], [0, 1]])
        assert done.done.wait(60) and done.state == "done", done.error
        os.kill(jobs.worker_pid, signal.SIGKILL)
        again = jobs.submit(_demo(), "quick", view=[[0, 1], [0, 1]])
        assert again.done.wait(60) and again.state == "done", again.error
        assert again.result["pid"] != done.result["pid"]  # a new worker
        np.testing.assert_allclose(again.model.velocity([[0.2, 0.1]]), done.model.velocity([[0.2, 0.1]]))
    finally:
        jobs.shutdown()


def test_a_fit_over_the_wall_time_limit_is_stopped_with_a_message(stand_in_model, tmp_path):
    from periodic_ds.app._jobs import JobManager

    jobs = JobManager(tmp_path, max_seconds=3.0, task=stand_in_model.sleep)
    try:
        jobs.warm_up()
        _until(lambda: jobs.worker_pid, 30, "the worker")
        _until(lambda: jobs._worker.ready or jobs._worker.conn.poll(0), 60, "the worker's imports")
        slow = jobs.submit(_demo(), "quick", view=[[0, 1], [0, 1]])
        assert slow.done.wait(30)
        assert slow.state == "error" and "more than 3 s, the page's limit per fit" in slow.error
        assert slow.finished - slow.started < 3.0 + 5.0 + 2.0  # the limit, the stop's grace, a poll
        status = slow.status()
        assert status["state"] == "error" and status["error"] == slow.error
    finally:
        jobs.shutdown()


def _children(pid: int) -> set:
    """Every descendant of ``pid`` (from /proc), and the members of their process groups."""
    parents, groups = {}, {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        parents[int(stat.parent.name)], groups[int(stat.parent.name)] = int(fields[1]), int(fields[2])
    out, todo = set(), [pid]
    while todo:
        p = todo.pop()
        kids = [c for c, pp in parents.items() if pp == p and c not in out]
        out.update(kids)
        todo.extend(kids)
    return out | {c for c, g in groups.items() if g in out}


@pytest.fixture(scope="module")
def app_process(tmp_path_factory):
    """``periodic-ds app --host 0.0.0.0 --no-open`` as a user starts it, in its own process: (process, URL)."""
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    sock.close()
    cmd = [sys.executable, "-c", "from periodic_ds.cli import app; app()", "app", "--host", "0.0.0.0", "--port",
           str(port), "--no-open"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=tmp_path_factory.mktemp("app-cwd"))
    line = proc.stdout.readline()
    yield proc, line
    if proc.poll() is None:
        proc.kill()
        proc.wait(30)


@pytest.mark.skipif(sys.platform != "linux", reason="reads /proc")
def test_the_command_under_load_then_stopped_mid_fit(app_process):
    """40 fit requests at once from 8 clients; then Ctrl-C in the middle of a fit: no process, no semaphore left."""
    proc, line = app_process
    url, _, token = line.split()[3].partition("?token=")
    assert line.startswith("periodic-ds drawing page: http://127.0.0.1:") and len(token) >= 40, line
    base, auth = url.rstrip("/"), {"Authorization": f"Bearer {token}"}
    _until(lambda: _answers(base + "/api/settings", auth) == 200, 60, "the server")
    assert _answers(base + "/api/settings", {}) == 401
    assert _answers(base + "/api/settings?token=" + token, {}) == 200

    body = {"points": stroke(1.0).tolist(), "preset": "quick"}
    answers, latencies, stop = [], [], threading.Event()

    def client(k):
        with httpx.Client(base_url=base, headers=auth, timeout=20) as http:
            for _ in range(5):
                r = http.post("/api/fit", json=body)
                answers.append((r.status_code, r.headers.get("retry-after"), r.json()))

    def settings_probe():
        with httpx.Client(base_url=base, headers=auth, timeout=20) as http:
            while not stop.is_set():
                t0 = time.perf_counter()
                assert http.get("/api/settings").status_code == 200
                latencies.append(time.perf_counter() - t0)
                time.sleep(0.05)

    probe = threading.Thread(target=settings_probe)
    probe.start()
    t0 = time.monotonic()
    clients = [threading.Thread(target=client, args=(k,)) for k in range(8)]
    for c in clients:
        c.start()
    for c in clients:
        c.join(60)
    time.sleep(1.0)  # the probe keeps asking while the first fit runs
    stop.set()
    probe.join(30)
    assert time.monotonic() - t0 < 60 and len(answers) == 40
    codes = [a[0] for a in answers]
    assert set(codes) <= {202, 429, 503}, codes
    assert codes.count(429) >= 1 and codes.count(202) >= 1
    assert all(a[1] and int(a[1]) >= 1 and "busy" in a[2]["detail"] for a in answers if a[0] == 429)
    assert codes.count(202) <= 1 + 3  # the running fit and the default queue of 3
    assert latencies and max(latencies) < 1.0, f"/api/settings took up to {max(latencies):.2f} s"
    assert _answers(base + "/api/settings", auth) == 200  # alive afterwards

    accepted = [a[2]["id"] for a in answers if a[0] == 202]
    with httpx.Client(base_url=base, headers=auth, timeout=20) as http:
        _until(lambda: any(http.get(f"/api/jobs/{j}").json()["state"] == "fitting" for j in accepted), 60,
               "a fit to be running")
    descendants = _children(proc.pid)
    assert descendants, "the server has no worker process"
    proc.send_signal(signal.SIGINT)  # Ctrl-C, in the middle of the fit
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    assert "leaked" not in err and "Traceback" not in err, err
    _until(lambda: all(_gone(p) for p in descendants), 15, f"the processes {sorted(descendants)} to end")
    left = [f for p in [proc.pid, *descendants] for f in glob.glob(f"/dev/shm/*-{p}-*")]
    assert not left, f"named semaphores left behind: {left}"  # what a multiprocessing queue would leave


def _answers(url, headers) -> int | None:
    try:
        return httpx.get(url, headers=headers, timeout=5).status_code
    except httpx.HTTPError:
        return None


def test_the_page_says_when_the_server_is_busy(stand_in_model, browser, tmp_path):
    """A queue with no waiting room: the page's second fit request is refused (429), and the page says so."""
    from selenium.webdriver.common.by import By

    app = create_app(tmp_path, token=TOKEN, max_waiting=0, task=stand_in_model.sleep)
    with _uvicorn(app) as url:
        d = browser
        d.get(url + f"/?token={TOKEN}")
        canvas = d.find_element(By.ID, "plot")
        w = canvas.rect["width"]
        loop = kidney(np.linspace(0, 2 * np.pi, 61), center=(0, 0), size=0.32 * w) * [1, -1]
        _draw(d, canvas, loop)
        try:
            _wait(lambda: canvas.get_attribute("data-state") == "fitting" and "Fitting" in
                  d.find_element(By.ID, "status").text, 30, "the first fit to be accepted")
        except AssertionError as exc:
            raise AssertionError(f"{exc}: {d.find_element(By.ID, 'status').text!r}, "
                                 f"{d.find_element(By.ID, 'error').text!r}") from None
        d.find_element(By.ID, "refit").click()  # a second fit while the first runs: no room in the queue
        _wait(lambda: canvas.get_attribute("data-busy"), 30, "the refusal")
        status, error = d.find_element(By.ID, "status").text, d.find_element(By.ID, "error").text
        assert "server is busy" in status and "Try again in about" in status, status
        assert "already waiting" in error and "try again in" in error, error
