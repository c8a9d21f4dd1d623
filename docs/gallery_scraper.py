"""The gallery's image scraper: the matplotlib ``Figure`` objects an example holds.

periodic-ds draws on ``matplotlib.figure.Figure`` objects that pyplot does
not manage (``periodic_ds.plot`` returns one), so sphinx-gallery's own
scraper, which asks pyplot for its figures, would find none.  This one
looks through the example's variables after each code block and shows
every ``Figure`` it has not shown yet (also inside lists, tuples and
dicts), then any pyplot figure.
"""

from __future__ import annotations

from matplotlib.figure import Figure
from sphinx_gallery.scrapers import figure_rst, matplotlib_scraper

_SHOWN: dict = {}  # example file -> {id: figure} already shown (held, so that no new figure reuses an id)


def _figures(value, depth=0):
    if isinstance(value, Figure):
        yield value
    elif depth < 2 and isinstance(value, (list, tuple)):
        for item in value:
            yield from _figures(item, depth + 1)
    elif depth < 2 and isinstance(value, dict):
        for item in value.values():
            yield from _figures(item, depth + 1)


def figure_scraper(block, block_vars, gallery_conf, **kwargs):
    """Save the block's new figures as the gallery's images; returns their reST."""
    shown = _SHOWN.setdefault(block_vars["src_file"], {})
    paths = []
    for name, value in list(block_vars["example_globals"].items()):
        if name.startswith("_"):
            continue
        for fig in _figures(value):
            if id(fig) in shown:
                continue
            shown[id(fig)] = fig
            path = next(block_vars["image_path_iterator"])
            fig.savefig(path, dpi=90)
            paths.append(path)
    rst = figure_rst(paths, gallery_conf["src_dir"]) if paths else ""
    return rst + matplotlib_scraper(block, block_vars, gallery_conf, **kwargs)
