"""Check a learned model's guarantees, then search hyperparameters with Optuna (the ``tune`` extra).

    python examples/verify_and_tune.py [--epochs N] [--trials T]
"""

from __future__ import annotations

import argparse

from periodic_ds import PeriodicDS, datasets
from periodic_ds.tuning import tune
from periodic_ds.verify import verify


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--epochs", type=int, default=2000)
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--n-init", type=int, default=5)
    args = ap.parse_args(argv)
    demo = datasets.synthetic("rose", random_state=0)
    model = PeriodicDS(epochs=args.epochs, n_init=args.n_init, random_state=0).fit(demo)
    report = verify(model, grid=80, basin=4)
    print(report.table())
    print("verdict:", report.verdict)

    result = tune(demo, n_trials=args.trials, storage="memory", epochs=max(50, args.epochs // 2),
                  base_params={"n_init": 1}, random_state=0)
    print(f"best held-out score {result.best_value:.4f} with {result.best_params}")
    tuned = result.model(epochs=args.epochs, n_init=args.n_init).fit(demo)
    print("tuned model:", verify(tuned, grid=80, basin=4).verdict)


if __name__ == "__main__":
    main()
