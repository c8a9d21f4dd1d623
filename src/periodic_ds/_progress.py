"""A progress bar over the named stages of one computation (tqdm).

``verify``, ``evaluate`` and the command line's ``plot`` and ``simulate``
run a few long stages each (batched rollouts, grid evaluations, figures)
rather than many equal steps, so their progress is one bar whose count is
the stages done and whose label names the stage running, with the elapsed
time.  tqdm writes to stderr, so piped standard output stays clean.
"""

from __future__ import annotations

from collections.abc import Sequence

from tqdm.auto import tqdm

__all__ = ["Stages"]


class Stages:
    """Progress over ``names``, one stage after the other.

    ``start(name)`` marks the stage before it done and labels the bar with
    ``name``; leaving the ``with`` block marks the last stage done and closes
    the bar.  With ``enabled=False`` nothing is drawn.

    Parameters
    ----------
    desc : str
        The bar's label, e.g. ``"verify"``.
    names : sequence of str
        The stages, in the order they will run (their number is the bar's total).
    enabled : bool
    """

    def __init__(self, desc: str, names: Sequence[str], enabled: bool = True):
        self.names = tuple(names)
        self._bar = tqdm(total=len(self.names), desc=desc, disable=not enabled, unit="stage", leave=False,
                         bar_format="{desc}: {n_fmt}/{total_fmt} stages |{bar}| {elapsed} {postfix}")
        self._running = False

    def start(self, name: str) -> None:
        """Begin stage ``name`` (one of ``names``), ending the one before."""
        if name not in self.names:
            raise ValueError(f"unknown stage {name!r}; the stages are {list(self.names)}")
        if self._running:
            self._bar.update(1)
        self._running = True
        self._bar.set_postfix_str(name)

    def __enter__(self) -> Stages:
        return self

    def __exit__(self, *exc) -> None:
        if self._running and exc[0] is None:
            self._bar.update(1)
        self._bar.close()
