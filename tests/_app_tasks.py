"""Stand-ins for the drawing page's fit, run in its worker process by the queue tests (tests/test_app.py).

Module-level functions, so that the job manager can send them to its spawned
worker by reference (tests/ is on the worker's ``sys.path``, inherited from
pytest's).  They burn no CPU, so that the queue, limit and crash tests cost
only the worker's start-up.
"""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path

#: The environment variable naming a saved model that :func:`copy_model` hands back as "fitted".
MODEL_ENV = "PERIODIC_DS_TEST_MODEL"


def sleep(job_dir, positions, dt, params) -> dict:
    """A fit that never ends on its own (an hour of sleep): for the wall-time limit, kills and stops."""
    Path(job_dir, "status.json").write_text('{"stage": "sleeping", "time": 0}')
    time.sleep(3600)
    return {"error": "not reached"}


def copy_model(job_dir, positions, dt, params) -> dict:
    """A fit that succeeds at once: the model named by ``$PERIODIC_DS_TEST_MODEL``, with a made-up result."""
    shutil.copy(os.environ[MODEL_ENV], Path(job_dir) / "model.safetensors")
    return {"verify": {"passed": True, "verdict": "PASSED (stand-in)", "checks": []}, "warnings": [],
            "fit_seconds": 0.0, "verify_seconds": 0.0, "energy": "flow", "period": 1.0, "pid": os.getpid()}
