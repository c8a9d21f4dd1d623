"""Sphinx configuration of the periodic-ds documentation (``sphinx-build -W -b html docs <out>``).

The API reference is written at each build from the package's own lists of
public names (``periodic_ds.__all__`` and every public module's ``__all__``),
so that a name added to an ``__all__`` is documented without touching this
folder.  The gallery is ``examples/``, executed at every build.  Nothing is
fetched from the network: no intersphinx; references to other projects'
objects are left as plain text (``nitpick_ignore_regex``).
"""

from __future__ import annotations

import importlib
import inspect
import os
import sys
import warnings
from pathlib import Path

os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("PERIODIC_DS_THREADS", "1")
os.environ.setdefault("MUJOCO_GL", "egl")

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))  # the gallery's figure scraper

import periodic_ds  # noqa: E402

project = "periodic-ds"
author = "The periodic-ds developers"
copyright = "the periodic-ds developers"  # noqa: A001
release = periodic_ds.__version__
version = release

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
    "numpydoc",
    "myst_parser",
    "sphinx_gallery.gen_gallery",
]

source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
exclude_patterns = ["_build", "api/generated/*.examples", "auto_examples/*.ipynb", "auto_examples/*.py",
                    "auto_examples/*.zip", "auto_examples/*.json", "auto_examples/*.md5",
                    "make_bad_input_table.py"]
templates_path = ["_templates"]

# --------------------------------------------------------------------------- HTML
html_theme = "pydata_sphinx_theme"
html_title = f"periodic-ds {release}"
html_theme_options = {
    "navigation_with_keys": False,
    "show_toc_level": 2,
    "navbar_align": "left",
    "footer_start": ["copyright"],
    "footer_end": ["sphinx-version"],
    "secondary_sidebar_items": ["page-toc"],
}
html_static_path = []
html_show_sourcelink = False

# --------------------------------------------------------------------------- autodoc, numpydoc, myst
autosummary_generate = True
autosummary_imported_members = True
autodoc_default_options = {"members": True, "undoc-members": False, "member-order": "bysource"}
autodoc_typehints = "none"  # the numpydoc sections state the types (shapes, units); signatures stay short
autodoc_preserve_defaults = True
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = True
numpydoc_xref_ignore = "all"  # only the aliases below, and dotted names, are cross-referenced
numpydoc_xref_aliases = {
    "PeriodicDS": "periodic_ds.fit.PeriodicDS",
    "PeriodicSystem": "periodic_ds.system.PeriodicSystem",
    "Demonstration": "periodic_ds.datasets.Demonstration",
    "VerifyReport": "periodic_ds.verify.VerifyReport",
    "Controller": "periodic_ds.control.Controller",
    "SimResult": "periodic_ds.sim.SimResult",
    "TuneResult": "periodic_ds.tuning.TuneResult",
    "FlowEnergy": "periodic_ds.energy.FlowEnergy",
    "NeumEnergy": "periodic_ds.energy.NeumEnergy",
    "GPVelocityField": "periodic_ds.dynamics.GPVelocityField",
    "RuntimeState": "periodic_ds.runtime.RuntimeState",
}
myst_heading_anchors = 3
myst_enable_extensions = ["dollarmath"]
suppress_warnings = ["myst.header"]  # design.md starts at "#" and numbers its sections by hand

nitpicky = True
# Other projects' objects: without intersphinx (no network at build time) they stay plain text.
nitpick_ignore_regex = [
    (r"py:.*", r"(numpy|np|scipy|torch|matplotlib|sklearn|optuna|mujoco|pybullet|fastapi|starlette|uvicorn"
               r"|safetensors|typer|tqdm|pathlib|os|typing|collections|collections\.abc|dataclasses|enum|io"
               r"|concurrent|multiprocessing|threading|json|abc|warnings|numba)(\..*)?"),
    (r"py:.*", r"(int|float|str|bool|bytes|dict|list|tuple|set|frozenset|object|type|callable|None|Ellipsis"
               r"|Exception|ValueError|TypeError|KeyError|RuntimeError|RuntimeWarning|UserWarning|Warning"
               r"|FileNotFoundError|OSError|ImportError|NotImplementedError|AttributeError|IndexError"
               r"|NamedTuple|Path|Sequence|Mapping|Iterable|Iterator|Callable|Any|Optional|Union|Literal"
               r"|ndarray|array|array_like|array-like|path-like|PathLike|Figure|Axes|Tensor|Module|Rotation"
               r"|float64|int64|function|iterable|sequence|mapping|generator)"),
    # the package's private modules and helpers: the public name is documented, the private path is not
    (r"py:.*", r"(periodic_ds\.)?([\w.]*\.)?_\w+(\..*)?"),
    # numpydoc's links of builtin types and numpy terms point into other projects' inventories
    (r"py:.*", r"python:.*"),
    (r"std:(term|ref|label)", r"(numpy|python):.*|generic type|meta-estimator|metadata_routing"),
    (r"py:mod", r"contourpy|tempfile|periodic_ds\.grids"),
    (r"py:func", r"tempfile\..*"),
    # names a docstring uses for what it does not export (module constants, attributes of instances)
    (r"py:(data|attr|meth|func|obj)", r"(periodic_ds\.[\w.]*\.)?(PROGRESS_MIN_WORK|PROGRESS_SECONDS|JUMP|"
                                      r"last_state_ok|pose_velocity|estimate_velocity|save|zeros|empty|dtype|flow_layout|STOPPING)"),
]

# --------------------------------------------------------------------------- the gallery
sphinx_gallery_conf = {
    "examples_dirs": str(ROOT / "examples"),
    "gallery_dirs": "auto_examples",
    "filename_pattern": r".*\.py",  # every example is executed
    "ignore_pattern": r"__init__\.py|_helpers\.py",
    "image_scrapers": ("gallery_scraper.figure_scraper",),  # by name: the configuration stays picklable
    "abort_on_example_error": True,
    "only_warn_on_example_error": False,
    "remove_config_comments": True,
    "download_all_examples": False,
    "show_memory": False,
    "show_signature": False,
    "reference_url": {"periodic_ds": None},
    "doc_module": ("periodic_ds",),
    "backreferences_dir": "api/generated/backreferences",
    "within_subsection_order": "FileNameSortKey",
    "matplotlib_animations": False,
    "capture_repr": (),
    "min_reported_time": 0,
    "write_computation_times": True,
}


# --------------------------------------------------------------------------- the API pages
API = HERE / "api"
MODULES = list(periodic_ds._SUBMODULES) + ["app", "benchmark"]
#: the names of periodic_ds.__all__ that are objects (the rest are the modules and __version__)
MAIN = [n for n in periodic_ds.__all__ if n not in periodic_ds._SUBMODULES and n != "__version__"]


def _module(name: str):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return importlib.import_module(f"periodic_ds.{name}")


def _documented() -> dict:
    """``id(object) -> documented dotted name`` for every documented class and function.

    The main names are documented under ``periodic_ds``; every other public
    name under the first public module (in :data:`MODULES` order) whose
    ``__all__`` lists it and in which it is defined, else the first that lists it.
    """
    out = {id(getattr(periodic_ds, n)): f"periodic_ds.{n}" for n in MAIN}
    owners: dict = {}
    for mod_name in MODULES:
        mod = _module(mod_name)
        for name in mod.__all__:
            obj = getattr(mod, name)
            if not (inspect.isclass(obj) or inspect.isfunction(obj)) or id(obj) in out:
                continue
            defined_here = getattr(obj, "__module__", "").startswith(f"periodic_ds.{mod_name}")
            if id(obj) not in owners or (defined_here and not owners[id(obj)][1]):
                owners[id(obj)] = (f"periodic_ds.{mod_name}.{name}", defined_here)
    out.update({k: v for k, (v, _) in owners.items()})
    return out


DOCUMENTED = _documented()


def _title(text: str, char: str = "=") -> str:
    return f"{text}\n{char * len(text)}\n"


def write_api_pages(app=None) -> None:
    """One page per public module, and the index with the main names: autosummary stubs for the rest."""
    API.mkdir(exist_ok=True)
    pages = []
    for mod_name in MODULES:
        mod = _module(mod_name)
        full = f"periodic_ds.{mod_name}"
        own, elsewhere = [], []
        for name in mod.__all__:
            obj = getattr(mod, name)
            documented = DOCUMENTED.get(id(obj)) if (inspect.isclass(obj) or inspect.isfunction(obj)) else None
            (own if documented in (None, f"{full}.{name}") else elsewhere).append((name, documented))
        text = [_title(f"``{full}``"), f".. automodule:: {full}\n   :no-members:\n",
                f".. currentmodule:: {full}\n", ".. autosummary::\n   :toctree: generated/\n   :nosignatures:\n"]
        text += [f"   {name}" for name, _ in own]
        if elsewhere:
            text += ["", "Also in this module's ``__all__``, documented where they are defined:", ""]
            text += [f"* ``{name}``: :py:obj:`{target}`" for name, target in elsewhere]
        (API / f"{full}.rst").write_text("\n".join(text) + "\n")
        pages.append(full)
    main = "\n".join(f"   {n}" for n in MAIN)
    modules = "\n".join(f"   {p}" for p in pages)
    (API / "index.rst").write_text(f"""{_title("API reference")}
Everything below is generated from the docstrings of the public API: the
names of ``periodic_ds.__all__`` first, then each public module's
``__all__``.  Equation numbers are the paper's; shapes are written
``(n, D)`` (``n`` samples of ``D`` coordinates); lengths are in the
demonstration's units and times in seconds unless said otherwise.

.. currentmodule:: periodic_ds

The main names (``periodic_ds.__all__``)
----------------------------------------

``import periodic_ds`` loads neither torch nor numba: these names, and the
modules below, load on first use.

.. autosummary::
   :toctree: generated/
   :nosignatures:

{main}

.. data:: periodic_ds.__version__
   :no-index:

   The installed version, ``"{release}"`` here.

The modules
-----------

.. toctree::
   :maxdepth: 1

{modules}
""")


def write_cli_help() -> None:
    """Each command's ``--help``, as the console prints it, in ``api/generated/cli_help.txt`` (included by cli.rst)."""
    import typer.main
    from typer.testing import CliRunner

    from periodic_ds.cli import app as cli

    out = []
    for name in typer.main.get_command(cli).commands:
        res = CliRunner().invoke(cli, [name, "--help"], terminal_width=100, prog_name="periodic-ds")
        if res.exit_code != 0:
            raise RuntimeError(f"periodic-ds {name} --help failed: {res.output}")
        block = "\n".join("   " + line if line.strip() else "" for line in res.output.rstrip().splitlines())
        out.append(f"``{name}``\n{'-' * (len(name) + 4)}\n\n.. code-block:: text\n\n{block}\n")
    (API / "generated").mkdir(parents=True, exist_ok=True)
    (API / "generated" / "cli_help.txt").write_text("\n".join(out))


def resolve_alias(app, env, node, contnode):
    """A reference to a public object by another of its names (``periodic_ds.PeriodicDS``, the module where a
    function is defined, a name relative to the current module or class) is sent to where it is documented."""
    if node.get("refdomain") != "py":
        return None
    target = node["reftarget"].lstrip(".~")
    scopes = [s for s in (node.get("py:module"), node.get("py:class")) if s]
    candidates = [target] + [f"{node.get('py:module')}.{target}"] * bool(node.get("py:module"))
    if len(scopes) == 2:
        candidates.append(f"{scopes[0]}.{scopes[1]}.{target}")
    candidates += [f"periodic_ds.{m}.{target}" for m in MODULES] + [f"periodic_ds.{target}"]
    domain = env.get_domain("py")
    for cand in candidates:
        for resolved in (cand, _lookup(cand)):
            if resolved is None or resolved == node["reftarget"]:
                continue
            for role in (node["reftype"], "obj"):
                ref = domain.resolve_xref(env, node["refdoc"], app.builder, role, resolved, node, contnode)
                if ref is not None:
                    return ref
    return None


def drop_type_docstrings(app, what, name, obj, options, lines):
    """A constant without a doc comment would show its type's docstring (numpy's ndarray, say): show nothing."""
    doc = getattr(type(obj), "__doc__", None)
    if what in ("data", "attribute") and lines and isinstance(doc, str) and \
            "\n".join(lines).strip() == inspect.cleandoc(doc).strip():
        lines.clear()


def skip_foreign_inherited(app, what, name, obj, skip, options):
    """Classes list their inherited members (PeriodicSystem's come from private mixins) but only the package's:
    what a class inherits from torch, scikit-learn, tuple or Exception stays in those projects' documentation."""
    if skip or what != "class":
        return None
    target = obj.fget if isinstance(obj, property) else getattr(obj, "__func__", obj)
    if not (callable(target) or inspect.isdatadescriptor(obj)):
        return None  # a field or constant: its value's type says nothing about where it was defined
    module = getattr(target, "__module__", None) or ""
    return None if module.split(".")[0] == "periodic_ds" else True


def _lookup(dotted: str) -> str | None:
    """The documented name of the object ``dotted`` names (attributes after it kept), or None."""
    parts = dotted.split(".")
    if parts[0] != "periodic_ds":
        return None
    for cut in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:cut]))
        except ImportError:
            continue
        for i, attr in enumerate(parts[cut:], start=cut):
            if inspect.isclass(obj) or inspect.isfunction(obj):
                documented = DOCUMENTED.get(id(obj))
                if documented is not None:
                    return ".".join([documented, *parts[i:]])
            try:
                obj = getattr(obj, attr)
            except AttributeError:
                return None
        documented = DOCUMENTED.get(id(obj))
        return documented if documented is not None else None
    return None


def setup(app):
    write_api_pages()
    write_cli_help()
    app.connect("missing-reference", resolve_alias)
    app.connect("autodoc-process-docstring", drop_type_docstrings, priority=100)
    app.connect("autodoc-skip-member", skip_foreign_inherited)
    return {"parallel_read_safe": True}
