"""Run :func:`periodic_ds.verify.verify` on a model of every 2-D dataset.

Models come from ``--models DIR`` (``DIR/<name>/model.safetensors``, as
written by ``benchmarks/core_check.py``, or ``DIR/<name>.safetensors``) when
present, else they are fitted here (``--epochs``, ``--params JSON`` e.g. the
``best_params.json`` of ``periodic-ds tune``).  Writes ``OUT/REPORT.md`` (one
row per dataset, one column per check), ``OUT/results.json`` and
``OUT/<name>/verify.{json,png}``.

Usage::

    python benchmarks/verify_all.py -o benchmarks/results/verify [--models benchmarks/results/core]
        [--datasets star SShape] [--epochs 2000] [--params best_params.json] [--grid 160] [--basin 8]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import warnings
from pathlib import Path

os.environ.setdefault("MPLBACKEND", "Agg")

DATASETS = ["RShape", "SShape", "OShape", "IShape", "circle", "rectangle", "star", "star2", "unregular",
            "Z_shape", "J_shape"]


def get_model(name, models, params):
    from periodic_ds import PeriodicDS, datasets

    if models:
        for p in (Path(models) / name / "model.safetensors", Path(models) / f"{name}.safetensors"):
            if p.exists():
                return PeriodicDS.load(p), f"loaded {p}"
    demo = datasets.load(name)
    demo = [d.select([0, 1]) if d.dim > 2 else d for d in (demo if isinstance(demo, list) else [demo])]
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = PeriodicDS(**params).fit(demo)
    return model, f"fitted in {time.perf_counter() - t0:.0f} s"


def _fmt(v):
    return format(v, ".3g") if isinstance(v, float) else str(v)


def main():
    import torch

    torch.set_num_threads(1)
    from periodic_ds.plotting import write_verify
    from periodic_ds.verify import CHECKS, verify

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", default="benchmarks/results/verify")
    ap.add_argument("--models", default=None, help="folder of saved models to verify instead of fitting")
    ap.add_argument("--datasets", nargs="*", default=DATASETS)
    ap.add_argument("--epochs", type=int, default=None, help="epochs of the fits (default: the library's)")
    ap.add_argument("--params", default=None, help="JSON file of PeriodicDS parameters for the fits")
    ap.add_argument("--grid", type=int, default=160)
    ap.add_argument("--basin", type=int, default=8)
    args = ap.parse_args()
    params = {"random_state": 0}
    if args.params:
        params.update(json.loads(Path(args.params).read_text()))
    if args.epochs:
        params["epochs"] = args.epochs
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for name in args.datasets:
        print(f"verifying {name} ...", flush=True)
        try:
            model, how = get_model(name, args.models, params)
            t0 = time.perf_counter()
            rep = verify(model, grid=args.grid, basin=args.basin)
            write_verify(rep, out / name)
            rows.append({"name": name, "model": how, "verify_s": time.perf_counter() - t0, **rep.to_dict()})
        except Exception as exc:  # noqa: BLE001 - report and go on
            rows.append({"name": name, "error": f"{type(exc).__name__}: {exc}"})
    head = "| dataset | verdict | " + " | ".join(CHECKS) + " | model |"
    lines = ["# verify on every 2-D dataset", "", f"`python benchmarks/verify_all.py {' '.join(sys.argv[1:])}`",
             "", "Each cell: ok/FAIL and the check's value (see `periodic_ds.verify`).", "", head,
             "|" + "---|" * (len(CHECKS) + 3)]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['name']} | error: {r['error']} |" + " |" * (len(CHECKS) + 1))
            continue
        cells = {c["name"]: f"{'ok' if c['passed'] else '**FAIL**'} {_fmt(c['value'])}" for c in r["checks"]}
        lines.append(f"| {r['name']} | {'PASSED' if r['passed'] else 'FAILED'} | "
                     + " | ".join(cells.get(n, "-") for n in CHECKS) + f" | {r['model']} |")
    Path(out, "REPORT.md").write_text("\n".join(lines) + "\n")
    Path(out, "results.json").write_text(json.dumps(rows, indent=2, default=str) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
