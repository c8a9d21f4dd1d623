"""The drawing page (``periodic-ds app``): draw a loop in the browser, fit it, drag it, roll it out.

An application layer on top of the library, needing the ``app`` extra
(``pip install "periodic-ds[app]"``: FastAPI, uvicorn, python-multipart).
Nothing in the library imports it, and ``import periodic_ds`` does not load it.

* :func:`create_app` -- the FastAPI application (routes in :mod:`._server`);
* :func:`serve` -- run it with uvicorn;
* :func:`stroke_to_demonstration` -- the rule that turns a drawn stroke into
  the :class:`~periodic_ds.datasets.Demonstration` that is fitted (:mod:`._stroke`).

Fits run in a worker process (:mod:`._jobs`); the page animates rollouts
from the arrays the server returns (:mod:`._scene`).
"""

from ._server import STATIC, create_app, serve
from ._stroke import PreparedLoop, StrokeRule, file_to_demonstration, stroke_to_demonstration

__all__ = ["create_app", "serve", "STATIC", "stroke_to_demonstration", "file_to_demonstration", "StrokeRule",
           "PreparedLoop"]
