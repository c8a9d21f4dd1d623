"""Run every bad input we know of and write the table ``docs/bad_inputs.md``.

Usage: ``python docs/make_bad_input_table.py [--quick]`` (needs no data
folder; ``--quick`` skips the slow fit on 10⁶ samples).  Each row is
produced by running the case, so the table is what the code does.  A case
the library accepts is marked **accepted**; for demonstrations that are not
simple closed loops the table also shows what
:func:`periodic_ds.datasets._checks.check_loop` (to be called by ``fit``) and
:func:`periodic_ds.verify.verify` say.
"""

from __future__ import annotations

import json
import os
import struct
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

os.environ.setdefault("MPLBACKEND", "Agg")


def main(quick: bool = False):
    import torch

    torch.set_num_threads(1)
    import safetensors.numpy as stn

    from periodic_ds import Demonstration, PeriodicDS, datasets
    from periodic_ds.datasets._checks import check_loop
    from periodic_ds.verify import verify

    tmp = Path(tempfile.mkdtemp())
    rose = datasets.synthetic("rose", n_loops=2, points_per_loop=100)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = PeriodicDS(epochs=20, n_init=1, random_state=0, gp_max_points=60).fit(rose)
    good_path = model.save(tmp / "good.safetensors")
    good = good_path.read_bytes()
    header_len = struct.unpack("<Q", good[:8])[0]

    def write(name, text=None, data=None):
        p = tmp / name
        if data is not None:
            p.write_bytes(data)
        else:
            p.write_text(text)
        return p

    t = np.arange(60) * 0.02
    circle = np.column_stack([np.cos(t * 3), np.sin(t * 3)])
    tt = np.arange(600) * 0.02
    w = 2 * np.pi / 4.0
    rng = np.random.default_rng(0)
    shapes = {
        "figure eight": np.c_[np.sin(w * tt), np.sin(w * tt) * np.cos(w * tt)] + rng.normal(scale=0.005, size=(600, 2)),
        "straight line": np.c_[tt, 2 * tt],
        "line drawn back and forth": np.c_[np.sin(w * tt), 2 * np.sin(w * tt)],
        "open stroke (does not close)": np.c_[np.cos(w * tt / 6), np.sin(w * tt / 6)],
    }

    def fit_shape(key):
        """Fit a non-loop for real; report the fit, verify's verdict and check_loop's message."""
        demo = Demonstration(shapes[key], name=key)
        with warnings.catch_warnings(record=True) as rec:
            warnings.simplefilter("always")
            m = PeriodicDS(epochs=200, n_init=1, random_state=0, gp_max_points=150).fit(demo)
        warned = [str(x.message)[:80] for x in rec if "Convergence" not in x.category.__name__]
        rep = verify(m, grid=80, basin=4)
        try:
            check_loop(demo)
            proposed = "check_loop: passes"
        except Exception as exc:  # noqa: BLE001
            proposed = f"proposed check_loop → {type(exc).__name__}: {exc}"
        return (f"fit returns a model{' (warnings: ' + '; '.join(warned) + ')' if warned else ''}; "
                f"verify: {rep.verdict}. {proposed}")

    def million():
        big = datasets.synthetic("rose", n_loops=5000, points_per_loop=200, noise=0.003)
        t0 = time.perf_counter()
        check_loop(big)
        t_check = time.perf_counter() - t0
        if quick:
            return (f"Demonstration of {big.n_points} samples accepted; check_loop {t_check:.2f} s; "
                    "fit skipped (--quick)")
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            m = PeriodicDS(epochs=1, n_init=1, random_state=0, gp_max_points=100).fit(big)
        t_fit = time.perf_counter() - t0
        import resource

        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6
        return (f"Demonstration of {big.n_points} samples accepted; check_loop {t_check:.2f} s; fit with epochs=1 "
                f"took {t_fit:.1f} s (training of V {m.fit_times_['energy_s'][0]:.2f} s per epoch; peak memory of "
                f"the table's process so far {rss:.1f} GB)")

    def newer_version():
        arrays = stn.load_file(str(good_path))
        from safetensors import safe_open

        with safe_open(str(good_path), framework="np") as fh:
            meta = json.loads(fh.metadata()["header"])
        meta["format_version"] = meta["format_version"] + 1
        meta["library_version"] = "99.0.0"
        p = tmp / "newer.safetensors"
        stn.save_file(arrays, str(p), metadata={"header": json.dumps(meta, sort_keys=True)})
        return PeriodicDS.load(p)

    def newer_library_same_format():
        from periodic_ds.io import load_arrays, save_arrays

        arrays, meta = load_arrays(good_path)
        meta = {k: v for k, v in meta.items() if k not in ("format", "format_version", "sha256")}
        return PeriodicDS.load(save_arrays(tmp / "newer_lib.safetensors", arrays, dict(meta, library_version="99.0.0")))

    def edit_header_byte():
        k = good.find(b'max_speed\\": ') + len(b'max_speed\\": ')
        bad = bytearray(good)
        bad[k] = ord("9") if bad[k] != ord("9") else ord("8")
        m = PeriodicDS.load(write("edit_header.safetensors", data=bytes(bad)))
        return (f"loads silently with max_speed_ = {m.max_speed_:.4g} instead of {model.max_speed_:.4g}: the "
                "checksum covers the arrays, not the JSON header")

    def edit_data_byte():
        k = 8 + header_len + 100  # a byte inside the array data
        bad = bytearray(good)
        bad[k] ^= 0x01
        return PeriodicDS.load(write("edit_data.safetensors", data=bytes(bad)))

    def disk_full():
        import errno

        import periodic_ds.io as pio

        target = tmp / "keep_full.safetensors"
        target.write_bytes(good)
        real = pio.os.fsync

        def full(fd):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

        pio.os.fsync = full
        try:
            model.save(target)
        except OSError as exc:
            raised = str(exc)
        else:
            raised = "nothing"
        finally:
            pio.os.fsync = real
        intact = target.read_bytes() == good
        PeriodicDS.load(target)
        left = sorted(p.name for p in tmp.glob(f".{target.name}.*"))
        return ("safe" if intact and not left else "**unsafe**",
                f"save raised OSError: {raised}; old file intact: {intact} (and loads); temporary files left: "
                f"{left or 'none'}")

    def save_fails(exc_type):
        def run():
            target = tmp / f"keep_{exc_type.__name__}.safetensors"
            target.write_bytes(good)
            real = stn.save_file

            def half_then_fail(tensors, filename, metadata=None):
                real(tensors, filename, metadata=metadata)
                Path(filename).write_bytes(Path(filename).read_bytes()[: len(good) // 2])
                raise exc_type("simulated failure in the middle of writing")

            stn.save_file = half_then_fail
            try:
                model.save(target)
            except BaseException as exc:  # noqa: BLE001 - KeyboardInterrupt included
                raised = type(exc).__name__
            else:
                raised = "nothing"
            finally:
                stn.save_file = real
            intact = target.read_bytes() == good
            PeriodicDS.load(target)
            left = sorted(p.name for p in tmp.glob(f".{target.name}.*"))
            return ("safe" if intact and not left else "**unsafe**",
                    f"save raised {raised}; old file intact: {intact} (and loads); temporary files left: "
                    f"{left or 'none'}")
        return run

    def save_killed():
        target = tmp / "keep_killed.safetensors"
        target.write_bytes(good)
        code = (
            "import os, sys, safetensors.numpy as stn\n"
            "from pathlib import Path\n"
            "from periodic_ds import PeriodicDS\n"
            f"m = PeriodicDS.load({str(good_path)!r})\n"
            "real = stn.save_file\n"
            "def die(t, f, metadata=None):\n"
            "    real(t, f, metadata=metadata)\n"
            "    Path(f).write_bytes(Path(f).read_bytes()[:100])\n"
            "    os._exit(9)\n"
            "stn.save_file = die\n"
            f"m.save({str(target)!r})\n")
        env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1] / "src"))
        rc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True).returncode
        intact = target.read_bytes() == good
        PeriodicDS.load(target)
        left = sorted(p.name.split(".")[-1] for p in tmp.glob(f".{target.name}.*"))
        return ("safe" if intact else "**unsafe**",
                f"process killed (exit {rc}) in the middle of writing: old file intact: {intact} (and loads); "
                f"stale hidden temporary files left: {len(left)} (.{target.name}.*.tmp; nothing can remove "
                "them when the process dies)")

    def warned(fn):
        """Run ``fn``; an accepted case that warns reports the warning."""
        def run():
            with warnings.catch_warnings(record=True) as rec:
                warnings.simplefilter("always")
                out = fn()
            said = [f"{x.category.__name__}: {x.message}" for x in rec]
            return ("accepted, warns" if said else "**accepted**", "; ".join(said) + (f" → {out}" if out else ""))
        return run

    ellipse_t = np.arange(400) * 0.01
    ellipse = np.c_[0.05 * np.cos(ellipse_t * 4), 0.03 * np.sin(ellipse_t * 4)]

    def headerless_txyz():
        p = tmp / "txyz.csv"
        np.savetxt(p, np.c_[ellipse_t + 3, ellipse, np.full(400, 0.3)], delimiter=",")
        d = datasets.load_file(p)
        return f"read as {d.dim}-D positions with dt {d.dt:.3g} s from column {d.meta['time_column']} (time stamps)"

    def xy_file():
        p = tmp / "xy100.txt"
        np.savetxt(p, ellipse)
        d = datasets.load_file(p)
        return f"dt {d.dt} s"

    def decimal_commas():
        p = write("comma.csv", "x;y\n" + "".join(f"{a:.5f};{b:.5f}\n".replace(".", ",") for a, b in ellipse))
        d = datasets.load_file(p, dt=0.01)
        return f"read as {d.positions[0].round(5).tolist()} … ({d.n_points} rows)"

    def nan_option(mode):
        def run():
            bad = ellipse.copy()
            bad[[30, 31]] = np.nan
            d = Demonstration(bad, dt=0.01, nan=mode)
            return f"nan={mode!r}: {d.n_points} samples, meta {dict(d.meta)}"
        return run

    def approach():
        loops = datasets.synthetic("rose", n_loops=3, points_per_loop=186).positions * 0.1 + np.array([0.5, 0.0])
        home = loops[0] + 0.19 * np.array([np.cos(2.95), np.sin(2.95)])
        s = np.linspace(0.0, 1.0, 100, endpoint=False)[:, None]
        pos = np.vstack([home + s * (loops[0] - home), loops]) + np.random.default_rng(0).normal(0, 3e-4, (658, 2))
        d = Demonstration(pos, dt=0.01)
        kept = d.trim_approach()
        check_loop(kept)
        return (f"an approach of 100 samples from a home pose 0.19 m away that crosses the loop: trim_approach() "
                f"removed {d.n_points - kept.n_points}; check_loop passes on the rest")

    def torch_file():
        p = tmp / "model.pt"
        torch.save({"w": torch.zeros(3)}, p)
        return PeriodicDS.load(p)

    cases = [
        ("empty file", lambda: datasets.load_file(write("empty.txt", ""))),
        ("one line", lambda: datasets.load_file(write("one.txt", "1 2\n"))),
        ("non-numeric text", lambda: datasets.load_file(write("text.txt", "1 2\n3 four\n" * 20))),
        ("NaN row", lambda: Demonstration(np.vstack([circle[:30], [np.nan, 0], circle[31:]]))),
        ("inf row", lambda: Demonstration(np.vstack([circle[:30], [np.inf, 0], circle[31:]]))),
        ("NaN row in a file", lambda: datasets.load_file(write("nan.txt", "".join(
            f"{x} {y}\n" for x, y in np.vstack([circle[:30], [np.nan, 0], circle[31:]]))))),
        ("duplicated timestamps", lambda: Demonstration(circle, times=np.r_[t[:10], t[9], t[11:]])),
        ("non-monotone time", lambda: Demonstration(circle, times=np.r_[t[:10], t[12], t[11], t[10], t[13:]])),
        ("fewer than 20 points", lambda: Demonstration(circle[:7])),
        ("wrong shape (1-D)", lambda: Demonstration(np.zeros(50))),
        ("single point repeated", lambda: Demonstration(np.ones((50, 2)))),
        ("all-zero velocity", lambda: Demonstration(circle, velocities=np.zeros_like(circle))),
        ("figure eight (self-intersecting)", lambda: fit_shape("figure eight")),
        ("straight line", lambda: fit_shape("straight line")),
        ("line drawn back and forth", lambda: fit_shape("line drawn back and forth")),
        ("demonstration that does not close into a loop", lambda: fit_shape("open stroke (does not close)")),
        ("10⁶ points", million),
        ("mixed dimensions", lambda: PeriodicDS(epochs=2).fit([rose, Demonstration(np.c_[circle, circle[:, :1]])])),
        ("3-D demonstration that drifts (a helix)", lambda: PeriodicDS(epochs=2).fit(Demonstration(np.c_[circle, t]))),
        ("not periodic (trim_approach)", lambda: Demonstration(np.c_[t, t ** 2]).trim_approach()),
        ("unknown dataset name", lambda: datasets.load("Qshape")),
        ("missing data folder", lambda: datasets.data_dir(tmp / "nowhere")),
        ("NaN state to velocity()", lambda: model.velocity([[np.nan, 0.0]])),
        ("inf start to rollout()", lambda: model.rollout([[np.inf, 0.0]], t_max=1.0)),
        ("truncated model file", lambda: PeriodicDS.load(write("trunc.safetensors", data=good[: len(good) // 2]))),
        ("edited model file: one byte of the weights", edit_data_byte),
        ("edited model file: one byte of the JSON header", edit_header_byte),
        ("model file from a newer format version", newer_version),
        ("model file from a newer library, same format", newer_library_same_format),
        ("not a model file", lambda: PeriodicDS.load(write("junk.safetensors", "hello"))),
        ("missing model file", lambda: PeriodicDS.load(tmp / "missing.safetensors")),
        ("headerless t,x,y,z CSV", headerless_txyz),
        ("x,y file sampled at 100 Hz, no dt given", warned(xy_file)),
        ("raw array passed to fit without dt", warned(lambda: datasets.as_demonstrations(ellipse, "PeriodicDS")
                                                      and "")),
        ("fit(X, y) with targets y", lambda: PeriodicDS(epochs=1).fit(Demonstration(ellipse, dt=0.01), ellipse)),
        ("array shaped (2, n) (pydmps layout)", lambda: Demonstration(ellipse.T, dt=0.01)),
        ("decimal commas with ';'", decimal_commas),
        ("mixed separators", lambda: datasets.load_file(write("mixed.csv", "".join(
            f"{i},5 {i},25,{i}\n" for i in range(30))), dt=0.01)),
        ("mistyped file path", lambda: datasets.load_spec(str(tmp / "missing.csv"))),
        ("a name that is neither a file nor a dataset", lambda: datasets.load_spec("Qshape")),
        ("NaN rows, dropped on request", nan_option("drop")),
        ("NaN rows, interpolated on request", nan_option("interpolate")),
        ("approach from a home pose that crosses the loop", approach),
        ("a pickle given as a model", lambda: PeriodicDS.load(write("model.pkl", data=b"\x80\x04\x95" + bytes(40)))),
        ("a torch checkpoint given as a model", torch_file),
        ("an empty file given as a model", lambda: PeriodicDS.load(write("empty.safetensors", data=b""))),
        ("a JSON file given as a model", lambda: PeriodicDS.load(write("model.json", '{"weights": [1, 2]}'))),
        ("save fails with an error mid-write", save_fails(OSError)),
        ("save interrupted (Ctrl-C) mid-write", save_fails(KeyboardInterrupt)),
        ("process killed mid-save", save_killed),
        ("disk full during save (ENOSPC)", disk_full),
    ]
    rows = []
    for name, fn in cases:
        print(f"running: {name}", file=sys.stderr, flush=True)
        try:
            note = fn()
            outcome, msg = note if isinstance(note, tuple) else ("**accepted**", note if isinstance(note, str) else "")
        except Exception as exc:  # noqa: BLE001 - the table records what happens
            outcome, msg = type(exc).__name__, str(exc)
        msg = " ".join(msg.replace(str(tmp), "<tmp>").split())[:700]
        rows.append(f"| {name} | {outcome} | {msg.replace('|', '/')} |")
    lines = ["# Bad inputs and what happens", "",
             "Generated by `python docs/make_bad_input_table.py` (every row is a run of the case; "
             "**accepted** means no exception, and the message column then says what happened; "
             "*safe* marks a failure simulated during `save` that left the previous file intact).", "",
             "| input | result | message |", "|---|---|---|", *rows, ""]
    out = Path(__file__).with_name("bad_inputs.md")
    out.write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main(quick="--quick" in sys.argv[1:])
