"""Shared tuning in a real PostgreSQL server: two workers on one study, and a study resumed after a worker is killed.

The module fixture starts a throw-away server (Debian's ``postgresql``
package: ``initdb`` and ``pg_ctl`` from ``/usr/lib/postgresql/<version>/bin``)
in a temporary folder, as the ``postgres`` user when the tests run as root
(the server refuses root), and removes it at the end.  The PostgreSQL tests
are skipped only when no server binaries exist.  The first test needs no
server: the stale-trial handling of :func:`periodic_ds.tuning.tune` on SQLite.
"""

import glob
import os
import pwd
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

optuna = pytest.importorskip("optuna")

from periodic_ds import datasets  # noqa: E402
from periodic_ds.tuning import fail_stale_trials, resolve_storage, tune  # noqa: E402

optuna.logging.set_verbosity(optuna.logging.ERROR)
SRC = str(Path(__file__).resolve().parents[1] / "src")
S = optuna.trial.TrialState
# one tiny trial takes a few seconds
WORKER = [sys.executable, "-m", "periodic_ds.tuning", "--data", "synthetic:ellipse", "--epochs", "30",
          "--base", '{"gp_max_points": 60}', "--verify-grid", "0", "--no-prune", "--worker"]
ENV = dict(os.environ, PYTHONPATH=SRC + os.pathsep + os.environ.get("PYTHONPATH", ""), MPLBACKEND="Agg",
           PERIODIC_DS_THREADS="1")


def _server_bin():
    """The folder holding ``initdb``, ``pg_ctl`` and ``createdb`` (the newest Debian version, else PATH), or None."""
    found = sorted(glob.glob("/usr/lib/postgresql/*/bin/initdb"), key=lambda p: int(Path(p).parts[-3]))
    if found:
        return Path(found[-1]).parent
    on_path = shutil.which("initdb")
    return Path(on_path).parent if on_path and shutil.which("pg_ctl", path=str(Path(on_path).parent)) else None


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def postgres_url():
    """URL of a database in a fresh PostgreSQL server (password authentication over TCP); stopped and deleted after."""
    bindir = _server_bin()
    if bindir is None:
        pytest.skip("no PostgreSQL server binaries (initdb, pg_ctl): install Debian's 'postgresql' package")
    as_root = os.geteuid() == 0
    # the server refuses to run as root: then it runs as 'postgres' (made by the package), in a folder under /tmp
    # that this user can reach
    root = Path(tempfile.mkdtemp(prefix="periodic-ds-pg-", dir="/tmp" if as_root and os.path.isdir("/tmp") else None))
    as_user, owner = {}, None
    if as_root:  # subprocess switches the user itself: no runuser/su binary needed (CI's PATH may lack /usr/sbin)
        user = "postgres" if _has_user("postgres") else "nobody"
        owner = pwd.getpwnam(user)
        as_user = {"user": owner.pw_uid, "group": owner.pw_gid, "extra_groups": []}
    data, sock, log, pwfile = root / "data", root, root / "server.log", root / "pw"
    pwfile.write_text("s3cret\n")
    for path in (root, pwfile) if owner else ():
        os.chown(path, owner.pw_uid, owner.pw_gid)
    port = _free_port()

    def run(*cmd):
        out = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, timeout=60, **as_user)
        assert out.returncode == 0, f"{cmd[0]} failed:\n{out.stdout}\n{out.stderr}"

    try:
        run(bindir / "initdb", "-D", data, "-U", "tuner", f"--pwfile={pwfile}", "--auth-local=trust",
            "--auth-host=scram-sha-256", "-E", "UTF8", "--no-sync")
        opts = f"-k {sock} -p {port} -c listen_addresses=127.0.0.1 -c fsync=off -c synchronous_commit=off"
        run(bindir / "pg_ctl", "-D", data, "-l", log, "-o", opts, "-w", "-t", "30", "start")
        run(bindir / "createdb", "-h", sock, "-p", port, "-U", "tuner", "tuning")
        yield f"postgresql+psycopg://tuner:s3cret@127.0.0.1:{port}/tuning"  # psycopg: the 'test' extra
    finally:
        if (data / "postmaster.pid").exists():
            subprocess.run([str(bindir / "pg_ctl"), "-D", str(data), "-m", "immediate", "-w", "stop"],
                           capture_output=True, timeout=60, **as_user)
        shutil.rmtree(root, ignore_errors=True)


def _has_user(name) -> bool:
    try:
        pwd.getpwnam(name)
    except KeyError:
        return False
    return True


def _worker_pid(trial) -> int:
    return int(trial.user_attrs["worker"].rsplit(":", 1)[1])


@pytest.mark.filterwarnings("ignore:Heartbeat of storage:UserWarning")  # the dead trial is made with ask()
def test_resume_fails_a_dead_workers_trial_and_retries_its_parameters(tmp_path):
    """A RUNNING trial without a recent heartbeat is failed on resume, its point rerun, and the target reached."""
    storage, url = resolve_storage(tmp_path / "s.db", heartbeat=1, stale_after=1)
    study = optuna.create_study(study_name="s", storage=storage)
    dist = {"gamma": optuna.distributions.FloatDistribution(0.3, 5.0, log=True)}
    study.add_trial(optuna.trial.create_trial(params={"gamma": 1.0}, distributions=dist, value=0.5))
    dead = study.ask({"gamma": dist["gamma"]})
    storage.record_heartbeat(dead._trial_id)  # its worker beat once, then died
    gamma = dead.params["gamma"]
    assert fail_stale_trials(study) == []  # a fresh heartbeat: its worker may be alive
    time.sleep(2.2)  # SQL timestamps have whole seconds
    ellipse = datasets.synthetic("ellipse", n_loops=3, points_per_loop=80, noise=0.003)
    res = tune(ellipse, n_trials=5, storage=tmp_path / "s.db", study_name="s", epochs=30, until_complete=2,
               base_params={"gp_max_points": 60}, verify_grid=0, prune=False, heartbeat=1, stale_after=1, t_max=4.0)
    trials = optuna.load_study(study_name="s", storage=url).get_trials()
    assert [t.state for t in trials] == [S.COMPLETE, S.FAIL, S.COMPLETE]  # one trial run: the retry
    assert trials[0].value == 0.5
    assert trials[2].params["gamma"] == gamma and trials[2].system_attrs["failed_trial"] == dead.number
    assert res.n_complete == 2 and res.n_failed == 1
    # the target reached: a second resume runs nothing
    again = tune(ellipse, n_trials=5, storage=tmp_path / "s.db", study_name="s", epochs=30, until_complete=2,
                 base_params={"gp_max_points": 60}, verify_grid=0, heartbeat=1, stale_after=1)
    assert len(again.trials) == 3


def test_two_workers_share_one_study_in_postgres(postgres_url):
    cmd = WORKER + ["--storage", postgres_url, "--study", "two-workers", "--trials", "2"]
    procs = [subprocess.Popen(cmd + ["--seed", str(seed)], env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True) for seed in (1, 2)]
    outs = [p.communicate(timeout=120) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outs
    trials = optuna.load_study(study_name="two-workers", storage=postgres_url).get_trials()
    assert sorted(t.number for t in trials) == [0, 1, 2, 3]  # the sum of the two workers' trials
    assert all(t.state == S.COMPLETE for t in trials), [t.user_attrs.get("error") for t in trials]
    by_worker = sorted(_worker_pid(t) for t in trials)
    assert by_worker == sorted([procs[0].pid] * 2 + [procs[1].pid] * 2)


def test_a_study_resumed_after_a_worker_is_killed_mid_trial_loses_nothing(postgres_url):
    beat = ["--heartbeat", "1", "--stale-after", "1"]
    name = "killed"
    store, _ = resolve_storage(postgres_url, heartbeat=None)  # the test's own reader (it also makes the tables)
    first = subprocess.Popen(WORKER + beat + ["--storage", postgres_url, "--study", name, "--trials", "5",
                                              "--seed", "1"], env=ENV, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    try:
        study, running, t_end = None, None, time.monotonic() + 60
        while running is None and time.monotonic() < t_end and first.poll() is None:
            time.sleep(0.2)
            try:
                study = study or optuna.load_study(study_name=name, storage=store)
            except KeyError:  # not created yet
                continue
            trials = study.get_trials()
            # a trial still in its fit (no intermediate score yet) once one trial is complete
            if any(t.state == S.COMPLETE for t in trials):
                running = next((t for t in trials if t.state == S.RUNNING and not t.intermediate_values
                                and t.user_attrs.get("worker")), None)
        assert running is not None, first.communicate(timeout=5) if first.poll() is not None else "timed out"
        first.send_signal(signal.SIGKILL)
        first.wait(timeout=10)
        killed_at = time.monotonic()
    finally:
        if first.poll() is None:
            first.kill()
            first.wait()
    assert _worker_pid(running) == first.pid
    before = {t.number: t for t in study.get_trials() if t.state == S.COMPLETE}
    assert study.get_trials()[running.number].state == S.RUNNING  # the kill left it running
    n_target = len(before) + 1  # the interrupted point: the resumed worker must stop after it, not run its 10
    time.sleep(max(0.0, 2.5 - (time.monotonic() - killed_at)))  # its last heartbeat (<= 1 s before) is now stale
    second = subprocess.run(WORKER + beat + ["--storage", postgres_url, "--study", name, "--trials", "10",
                                             "--seed", "2", "--until-complete", str(n_target)],
                            env=ENV, capture_output=True, text=True, timeout=120)
    assert second.returncode == 0, (second.stdout, second.stderr)
    after = study.get_trials()
    assert after[running.number].state == S.FAIL
    for number, t in before.items():  # every complete trial is still there, unchanged
        assert after[number].state == S.COMPLETE and after[number].value == t.value
        assert after[number].params == t.params
    assert sum(t.state == S.COMPLETE for t in after) == n_target and len(after) == running.number + 2
    assert not [t for t in after if t.state in (S.RUNNING, S.WAITING)]
    retried = [t for t in after if t.system_attrs.get("failed_trial") == running.number]
    assert len(retried) == 1 and retried[0].state == S.COMPLETE and retried[0].params == running.params
    assert {_worker_pid(t) for t in after if t.number > running.number} == {_printed_pid(second)}


def _printed_pid(done) -> int:
    """The pid a finished worker printed in its summary line (``worker HOST:PID done; ...``)."""
    line = next(line for line in done.stdout.splitlines() if line.startswith("worker "))
    return int(line.split()[1].rsplit(":", 1)[1])
