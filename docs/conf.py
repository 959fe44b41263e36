"""Sphinx configuration of the documentation site (``python -m sphinx -W --keep-going -b html docs docs/_build/html``)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MPLBACKEND", "Agg")

import importlib.util  # noqa: E402

from surveillance_env import __version__  # noqa: E402

project = "drone-swarm-surveillance"
author = "the drone-swarm-surveillance authors"
release = version = __version__
copyright = "2026, " + author

extensions = [
    "myst_parser",
    "numpydoc",
    "sphinx.ext.autodoc",
    "sphinx_copybutton",
]
source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
exclude_patterns = ["_build"]
myst_enable_extensions = ["colon_fence"]

html_theme = "furo"
html_title = "drone-swarm-surveillance"
html_static_path: list[str] = []

# The API reference: the docstrings (numpydoc style), signatures without their type hints (the
# parameters' types are in the docstrings), every cross-reference checked.
autodoc_typehints = "none"
autodoc_member_order = "bysource"
autodoc_default_options = {"members": True, "show-inheritance": False}
# The BenchMARL extra's modules are documented without it installed too
autodoc_mock_imports = [m for m in ("torchrl", "tensordict", "benchmarl") if importlib.util.find_spec(m) is None]
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = False
numpydoc_attributes_as_param_list = False  # attributes get their own entries (cross-reference targets)
numpydoc_validation_checks: set[str] = set()
nitpicky = True
# Names of other projects (no inventories are fetched: the build runs offline).
nitpick_ignore_regex = [
    (
        r"py:.*",
        r"(stable_baselines3|gymnasium|pettingzoo|numpy|np|torch|th|pandas|pd|landlab|scipy|ray|onnxruntime|"
        r"tqdm|matplotlib|pathlib|typing|collections|dataclasses|argparse|concurrent|multiprocessing|"
        r"torchrl|tensordict|benchmarl)(\..*)?",
    ),
    (r"py:.*", r"'?(Any|Path|Callable|Sequence|Iterable|Iterator|Mapping|ClassVar|TypeVar|NamedTuple)\b.*"),
    # Stable-Baselines3's and torch's classes that docstrings name by their short names
    (r"py:class", r"(DQN|DQNPolicy|QNetwork|BasePolicy|BaseCallback|VecEnv|DictReplayBuffer|ReplayBuffer|Module)"),
]


def _resolve_short_names(app, env, node, contnode):
    """Resolve a Python reference by the one documented object it can only mean.

    Docstrings name classes where the packages export them (``surveillance_env.HeuristicPolicy``,
    ``algorithms.DRQN``) or by their bare names (``SurveillanceEnv``); the entries live in the
    defining modules (``surveillance_env.heuristic.HeuristicPolicy``). A reference whose last
    component names exactly one documented object of the same package resolves to it; any other
    stays unresolved, and nitpicky mode reports it.
    """
    if node.get("refdomain") != "py":
        return None
    from sphinx.util.nodes import make_refnode

    target = node["reftarget"].lstrip("~.")
    parts = target.split(".")
    domain = env.get_domain("py")
    packages = ("surveillance_env", "algorithms", "experiments")
    if parts[0] in packages:
        package, suffix = parts[0], "." + ".".join(parts[1:])
    else:
        package, suffix = (node.get("py:module") or "").split(".")[0], "." + target
    matches = [
        (name, obj)
        for name, obj in domain.objects.items()
        if name.endswith(suffix) and name.split(".")[0] == package and not obj.aliased
    ]
    if len(matches) > 1:  # one object documented where it is defined and where it is listed again
        matches = [(name, obj) for name, obj in matches if _defined_at(name)] or matches
    if len(matches) != 1:
        return _nearest_entry(app, env, node, contnode, target)
    name, obj = matches[0]
    return make_refnode(app.builder, node["refdoc"], obj.docname, obj.node_id, contnode, name)


def _python_object(name: str) -> tuple[bool, object]:
    """(found, object) for a dotted ``name``: a module, then attributes of it."""
    import importlib

    parts = name.split(".")
    for cut in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:cut]))
        except ImportError:
            continue
        for part in parts[cut:]:
            if part in getattr(obj, "__dataclass_fields__", {}):
                obj = None  # a dataclass field without a default value: it exists, as an attribute of instances
                continue
            if not hasattr(obj, part) and part not in getattr(obj, "__annotations__", {}):
                return False, None
            obj = getattr(obj, part, None)
        return True, obj
    return False, None


def _nearest_entry(app, env, node, contnode, target):
    """A constant or an attribute without an entry of its own: link to the entry of what holds it.

    ``:data:`COLUMNS``` in a module links to that module's page, ``:attr:`algo``` in a class's
    docstring to the class's entry, when the name exists there in Python (so a typo is still
    reported).
    """
    from sphinx.util.nodes import make_refnode

    domain = env.get_domain("py")
    module, cls = node.get("py:module") or "", node.get("py:class") or ""
    for full in (f"{module}.{cls}.{target}" if cls else None, f"{module}.{target}", target):
        if not full or full.startswith(".") or not _python_object(full)[0]:
            continue
        parts = full.split(".")
        for cut in range(len(parts) - 1, 0, -1):
            holder = ".".join(parts[:cut])
            if holder in domain.objects:
                obj = domain.objects[holder]
                return make_refnode(app.builder, node["refdoc"], obj.docname, obj.node_id, contnode, full)
            if holder in domain.modules:
                mod = domain.modules[holder]
                return make_refnode(app.builder, node["refdoc"], mod.docname, mod.node_id, contnode, full)
    return None


def _defined_at(name: str) -> bool:
    """Whether the documented ``name`` is where its object is defined (not a re-export)."""
    import importlib

    module, _, attr = name.rpartition(".")
    for _ in range(2):  # a class or function, or a member of a class
        try:
            owner = importlib.import_module(module)
        except ImportError:
            module, _, cls = module.rpartition(".")
            attr = f"{cls}.{attr}"
            continue
        obj = owner
        for part in attr.split("."):
            obj = getattr(obj, part, None)
        defined = getattr(obj, "__module__", None)
        return defined == module if defined else True
    return False


def setup(app):
    app.connect("missing-reference", _resolve_short_names)
