"""The drawing page (``periodic-ds app``): draw a loop in the browser, fit it, drag it, roll it out.

An application layer on top of the library, needing the ``app`` extra
(``pip install "periodic-ds[app]"``: FastAPI, uvicorn, python-multipart).
Nothing in the library imports it, and ``import periodic_ds`` does not load it.

* :func:`create_app` -- the FastAPI application (routes in :mod:`._server`);
* :func:`serve` -- run it with uvicorn;
* :func:`stroke_to_demonstration` -- the rule that turns a drawn stroke into
  the :class:`~periodic_ds.datasets.Demonstration` that is fitted (:mod:`._stroke`).

Every route but the static files needs the server's token (printed in the
start-up URL); fits queue, boundedly, for one worker process (:mod:`._jobs`),
each within a wall-time limit; the page animates rollouts
from the arrays the server returns (:mod:`._scene`).
"""

from ._server import STATIC, create_app, new_token, serve
from ._stroke import PreparedLoop, StrokeRule, file_to_demonstration, stroke_to_demonstration

__all__ = ["create_app", "serve", "new_token", "STATIC", "stroke_to_demonstration", "file_to_demonstration",
           "StrokeRule", "PreparedLoop"]
