"""Sphinx configuration of the torchrl_defog documentation site.

Build: ``pip install -e ".[docs]" && sphinx-build -W -b html docs docs/_build/html``.

The API reference is generated from the packages' ``__all__`` at build time (``api/*.rst``,
one page per group, one page per public name through autosummary), so a new public name
appears without editing the docs; the Markdown pages (guides, architecture, results) are read
by myst-parser from their own sources.
"""
from __future__ import annotations

import importlib
import os
import re
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT / "src"))
os.environ.setdefault("MUJOCO_GL", "egl")

project = "torchrl_defog"
author = "The torchrl_defog authors"
copyright = "2026, The torchrl_defog authors"
release = importlib.import_module("torchrl_defog").__version__

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.napoleon",
    "sphinx.ext.viewcode",
    "myst_parser",
    "sphinx_gallery.gen_gallery",
]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
exclude_patterns = ["_build", "probe_hcmr/*", "atari/*.json", "tutorials/*.ipynb", "tutorials/*.py"]

# -- the tutorials: executed when the site builds (sphinx-gallery, as TorchRL's are) -----------
# Sources are the scripts in the repository's tutorials/ folder; each runs top to bottom at build
# time and its figures and printed output are put on the page. An error stops the build.
sphinx_gallery_conf = {
    "examples_dirs": str(ROOT / "tutorials"),
    "gallery_dirs": "tutorials",
    "filename_pattern": r".*\.py$",  # every tutorial is executed, not only plot_*.py
    "abort_on_example_error": True,
    "download_all_examples": False,
    "remove_config_comments": True,
    "show_memory": False,
    "show_signature": False,
    "line_numbers": False,
    "reset_modules": ("matplotlib",),
    "image_scrapers": ("matplotlib",),
    "matplotlib_animations": False,
    "write_computation_times": True,
}
root_doc = "index"
templates_path = ["_templates"]

# -- autodoc / napoleon (the docstrings are Google style) ------------------------------------
autosummary_generate = True
autosummary_imported_members = True
autodoc_default_options = {"members": True, "show-inheritance": True, "member-order": "bysource"}
autodoc_typehints = "signature"
autodoc_typehints_format = "short"
# A method the package overrides without a docstring of its own is not documented with
# TorchRL's (e.g. Transform.forward's example of another transform): it is left out.
autodoc_inherit_docstrings = False
autodoc_mock_imports = ["hydra_plugins"]
napoleon_google_docstring = True
napoleon_numpy_docstring = False
napoleon_use_rtype = False
napoleon_use_param = False  # "Args:" as a list: its types are prose ("float or schedule")
napoleon_use_keyword = False
add_module_names = False

# -- cross references: broken ones are errors (-W), except names of other projects ------------
# The site is built offline (no intersphinx inventories can be fetched), so references into
# torch, TorchRL, tensordict, numpy, gymnasium and the standard library are left unresolved
# on purpose; every reference to this package must resolve.
nitpicky = True
nitpick_ignore_regex = [
    (r"py:.*", r"(torch|torchrl|tensordict|numpy|np|gymnasium|gym|minari|hydra|omegaconf|matplotlib|h5py|"
               r"transformers|ale_py|tqdm|submitit|hydra_plugins|typing_extensions|collections|concurrent|"
               r"dataclasses|pathlib|argparse|socket|threading|enum|abc|os|io|json|typing)(\..*)?"),
    (r"py:.*", r"(Tensor|TensorDict|TensorDictBase|NestedKey|Path|Module|Optional|Union|Callable|Sequence|"
               r"Iterable|Mapping|Any|List|Dict|Tuple|FrozenSet|Literal|optional|callable|iterable|"
               r"sequence|dict|list|tuple|int|float|str|bool|bytes|None|object|type|array|ndarray|"
               r"Generator|device|dtype|Size|Composite|TensorSpec|EnvBase|Transform|ReplayBuffer|"
               r"Sampler|Storage|Writer|Parameter|Optimizer|LRScheduler|DictConfig|Namespace|"
               r"ArgumentParser|PathLike|Iterator|Self|T|default|shape|N|B|K|TensorDictModule|"
               r"TensorDictModuleBase|DecisionTransformer\.DTConfig|DTConfig|ProbabilisticActor|Logger)"),
    (r"py:.*", r".*\.(Tensor|Generator|Module|Path|Parameter)"),
]

# -- HTML ------------------------------------------------------------------------------------
html_theme = "pydata_sphinx_theme"
html_title = f"torchrl_defog {release}"
html_static_path = ["_static"]
html_css_files = ["defog.css"]


def _repository_url() -> str | None:
    """The ``Repository`` entry of ``[project.urls]`` in pyproject.toml (one place for it)."""
    try:
        import tomllib
    except ImportError:  # Python 3.10
        return None
    urls = tomllib.loads((ROOT / "pyproject.toml").read_text()).get("project", {}).get("urls", {})
    return urls.get("Repository")


REPOSITORY = _repository_url()
html_theme_options = {
    # the version beside the name in the header, as TorchRL's site shows its own
    "logo": {"text": f"torchrl_defog {release}"},
    "navigation_depth": 3,
    "header_links_before_dropdown": 6,
    "show_toc_level": 2,
    "secondary_sidebar_items": ["page-toc", "sourcelink"],
    "footer_start": ["copyright"],
    "footer_end": ["sphinx-version"],
    "icon_links": ([{"name": "Source repository", "url": REPOSITORY, "icon": "fa-brands fa-github"}]
                   if REPOSITORY else []),
}
myst_heading_anchors = 3
myst_enable_extensions = ["colon_fence"]
suppress_warnings = ["myst.header"]  # pages included from the repository root start at level 2

# -- the API reference, grouped as TorchRL groups its own ----------------------------------
API_GROUPS = [
    ("envs", "Envs and transforms", "Frame dropping on the env side, and the drop processes both sides share.",
     ["torchrl_defog.envs", "torchrl_defog.drop"]),
    ("data", "Data", "Train-time frame dropping for TorchRL replay buffers, datasets and their generation.",
     ["torchrl_defog.data", "torchrl_defog.datasets"]),
    ("modules", "Modules", "The drop-span Decision Transformer, its actors and inference wrappers.",
     ["torchrl_defog.modules"]),
    ("objectives", "Objectives", "Losses beside TorchRL's own DTLoss / OnlineDTLoss.",
     ["torchrl_defog.objectives"]),
    ("trainers", "Trainers", "The offline loop, the stage hooks, checkpoints, the methods.",
     ["torchrl_defog.trainers", "torchrl_defog.trainers.algorithms"]),
    ("eval", "Evaluation", "Return versus test drop rate: sweeps, scores and plots.",
     ["torchrl_defog.eval", "torchrl_defog.agents"]),
    ("deploy", "Deploy", "A streaming controller, exported policies, frame-delay arithmetic.",
     ["torchrl_defog.deploy"]),
    ("configs", "Configs and Hydra", "Run configs, presets, and the Hydra ConfigStore entries.",
     ["torchrl_defog.configs", "torchrl_defog.hydra"]),
    ("families", "Env families", "The MuJoCo and Atari families and their registry.",
     ["torchrl_defog.families"]),
    ("base", "Devices, files and errors", "Device and precision choice, atomic writes and weights-only loads, "
     "the package's exceptions, SIGTERM handled as Ctrl-C.",
     ["torchrl_defog.devices", "torchrl_defog.io", "torchrl_defog.errors", "torchrl_defog.interrupt"]),
]


def public_names(module_name: str) -> list:
    """The module's public names (its ``__all__``), in their order."""
    module = importlib.import_module(module_name)
    names = getattr(module, "__all__", None)
    if names is None:
        raise RuntimeError(f"{module_name} has no __all__: the API reference lists public names from it")
    return list(names)


def write_api_pages() -> None:
    api = HERE / "api"
    api.mkdir(exist_ok=True)
    toc = []
    for slug, title, blurb, modules in API_GROUPS:
        lines = [title, "=" * len(title), "", blurb, ""]
        for mod in modules:
            lines += [f"``{mod}``", "-" * (len(mod) + 4), "", f".. automodule:: {mod}", "   :no-members:", "",
                      f".. currentmodule:: {mod}", "", ".. autosummary::", "   :toctree: generated",
                      "   :nosignatures:", ""]
            lines += [f"   {name}" for name in public_names(mod)] + [""]
        text = "\n".join(lines)
        page = api / f"{slug}.rst"
        if not page.exists() or page.read_text() != text:  # unchanged pages keep their mtime
            page.write_text(text)
        toc.append(f"   {slug}")
    index = "\n".join(["API reference", "=============", "",
                       "Every public name of every subpackage, with the example of its docstring.", "",
                       ".. toctree::", "   :maxdepth: 1", "", *toc, ""])
    if not (api / "index.rst").exists() or (api / "index.rst").read_text() != index:
        (api / "index.rst").write_text(index)


write_api_pages()


# -- napoleon: attribute docstrings here are prose ---------------------------------------------
# Napoleon reads the first line of an attribute's docstring as "type: description", so a field
# documented as "Re-draw the mask every this many batches (paper: 100)." would get the type
# "Re-draw the mask ... (paper". The package never writes types there (the annotations carry them).
from sphinx.ext.napoleon.docstring import GoogleDocstring  # noqa: E402


def _attribute_as_prose(self):
    return self._consume_to_end()


GoogleDocstring._parse_attribute_docstring = _attribute_as_prose


# -- references to re-exported names --------------------------------------------------------
# Docstrings name classes where users import them (``torchrl_defog.MarkovDrop``,
# ``torchrl_defog.data.sampler.FrameDropSampler``); the reference documents each once, under its
# subpackage. A reference into the package that does not resolve as written resolves to the one
# documented object of that name, or stays broken (an error with -W).
def _real_object(dotted: str) -> bool:
    """Whether ``dotted`` names an object that exists (a module, or an attribute path in one)."""
    parts = dotted.split(".")
    for cut in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:cut]))
        except ImportError:
            continue
        try:
            for attr in parts[cut:]:
                obj = getattr(obj, attr)
        except AttributeError:
            return False
        return True
    return False


def _package_attribute(name: str) -> bool:
    """Whether a module of the package already imported defines ``name`` (a short reference)."""
    head = name.split(".")[0]
    return any(mod.startswith("torchrl_defog") and hasattr(obj, head) and _real_object(f"{mod}.{name}")
               for mod, obj in list(sys.modules.items()) if obj is not None)


def _candidates(node) -> list:
    """Where a reference may point: as written, and inside the class / module it was written in."""
    target = node.get("reftarget", "").lstrip("~.")
    module, cls = node.get("py:module"), node.get("py:class")
    out = [target]
    if module and cls:
        out.append(f"{module}.{cls}.{target}")
    if module:
        out.append(f"{module}.{target}")
    return [c for c in out if c.startswith("torchrl_defog")]


def _resolve_reexport(app, env, node, contnode):
    if node.get("refdomain") != "py":
        return None
    target = node.get("reftarget", "")
    internal = next((c for c in _candidates(node) if _real_object(c)), None)
    if internal is None and not target.startswith("torchrl_defog") and _package_attribute(target.lstrip("~.")):
        internal = target
    if not target.startswith("torchrl_defog."):
        # a short name of the package's own (a method of the same class, a module function):
        # the site does not document it on its own page; it is shown as code. A short name that
        # exists nowhere stays broken.
        return contnode if internal is not None and not _is_foreign(target) else None
    domain = env.get_domain("py")
    name = target.rsplit(".", 1)[-1]
    owner = target.rsplit(".", 2)[-2] if target.count(".") >= 2 else None
    found = [full for full in domain.objects
             if full.startswith("torchrl_defog.") and full.rsplit(".", 1)[-1] == name
             and (owner is None or not owner[:1].isupper() or full.rsplit(".", 2)[-2] == owner)]
    places = {(domain.objects[full].docname, domain.objects[full].node_id): full for full in found}
    if len(places) != 1:  # an object is listed under its public and its canonical name
        # an internal object the reference does not document (a private helper, an internal
        # module): shown as code; a name that does not exist stays broken
        return contnode if internal is not None else None
    from sphinx.util.nodes import make_refnode

    (docname, node_id), full = next(iter(places.items()))
    return make_refnode(app.builder, node["refdoc"], docname, node_id, contnode, full)


def _is_foreign(target: str) -> bool:
    return any(re.fullmatch(pattern, target) for _, pattern in nitpick_ignore_regex)


def _drop_type_docstrings(app, what, name, obj, options, lines):
    # a module constant (a dict of presets, a table of envs) has no docstring of its own:
    # autodoc would show its type's (dict's) instead
    if what in ("data", "attribute") and not isinstance(obj, type) and lines:
        own = type(obj).__doc__ or ""
        if "\n".join(lines).strip() and "\n".join(lines).split() == own.split():
            lines[:] = []


def _public_bases(app, name, obj, options, bases):
    # "Bases: _DropStreams, Transform" names a private helper the reader cannot import: a
    # private base is replaced by its own bases, so the page shows what the class is to a user
    out = []
    todo = list(bases)
    while todo:
        base = todo.pop(0)
        if base.__name__.startswith("_") and base is not object:
            todo[:0] = [b for b in base.__bases__ if b is not object]
        elif base not in out:
            out.append(base)
    bases[:] = out


_SECTION = re.compile(r"^(Args|Arguments|Keyword Args|Attributes|Returns|Yields|Raises|Examples?|Note|Notes|"
                      r"Warning|Warnings|See Also|Reference|References|Methods|Todo)\s*:\s*$")


def _example_first(app, what, name, obj, options, lines):
    # A class or function page opens with its summary sentence and its example, as TorchRL's
    # do; the explanation, the arguments and the rest follow. The docstrings keep their own
    # order (summary, prose, Args, Examples): only the page moves the "Examples:" section up.
    if what not in ("class", "function") or not lines:
        return
    start = next((i for i, line in enumerate(lines) if re.fullmatch(r"Examples?\s*:\s*", line)), None)
    if start is None:
        return
    end = next((i for i in range(start + 1, len(lines))
                if lines[i] and not lines[i][0].isspace() and _SECTION.match(lines[i])), len(lines))
    summary_end = next((i for i, line in enumerate(lines) if not line.strip()), len(lines))
    if start <= summary_end + 1:
        return
    example = lines[start:end]
    while example and not example[-1].strip():
        example.pop()
    rest = lines[:start] + lines[end:]
    lines[:] = rest[:summary_end] + [""] + example + [""] + rest[summary_end:]


# -- names in the guides and results link to their API pages ---------------------------------
# The guides, the results and the changelog write the package's names as code (`FrameDropTransform`,
# `make_defog_buffer(data, ...)`), and most of them are also read on the repository's web view,
# where a MyST role would show as raw text. On the site each such literal that names a public
# object of the API reference (or calls it) becomes a link to that object's page, as a
# ``{py:obj}`` role would; a literal that names nothing documented, or more than one object,
# stays plain code. Explicit roles work as well and are used where a page is the site's own.
_NAME = re.compile(r"(?:torchrl_defog\.[\w.]*\.)?([A-Za-z_]\w*)(\.[A-Za-z_]\w*)?(\(.*\))?")


def _api_pages(env) -> dict:
    """short name -> (docname, anchor) of every object with its own API page, if unique."""
    found: dict = {}
    for full, entry in env.get_domain("py").objects.items():
        if entry.docname == f"api/generated/{full}" and entry.objtype in ("class", "function", "exception",
                                                                          "data"):
            found.setdefault(full.rsplit(".", 1)[-1], set()).add((entry.docname, entry.node_id, full))
    return {name: next(iter(v)) for name, v in found.items() if len(v) == 1}


def _link_names(app, doctree, fromdocname):
    from docutils import nodes
    from sphinx import addnodes

    pages = getattr(app.env, "_defog_api_pages", None)
    if pages is None:
        pages = app.env._defog_api_pages = _api_pages(app.env)
    for lit in list(doctree.findall(nodes.literal)):
        if isinstance(lit.parent, (nodes.reference, addnodes.pending_xref, nodes.literal_block)):
            continue
        m = _NAME.fullmatch(lit.astext().strip())
        if not m or m.group(1) not in pages:
            continue
        docname, anchor, full = pages[m.group(1)]
        if docname == fromdocname:
            continue
        uri = app.builder.get_relative_uri(fromdocname, docname)
        ref = nodes.reference("", "", internal=True, refuri=f"{uri}#{anchor}", reftitle=full)
        lit.replace_self(ref)
        ref += lit


def _link_included_reports(app, relative_path, parent_docname, content):
    # RESULTS.md links the grid's full report by its path in the repository; on the site that
    # report is its own page
    content[0] = content[0].replace("](results/base/RESULTS.md", "](docs/results_report.md")
    content[0] = content[0].replace("](results/base/predicted/RESULTS.md", "](docs/results_predicted.md")
    # the changelog (at the repository root) links the results page by its file there
    content[0] = content[0].replace("](RESULTS.md)", "](docs/results.md)")
    content[0] = content[0].replace("](CHANGELOG.md)", "](docs/changelog.md)")


def setup(app):
    app.connect("include-read", _link_included_reports)
    app.connect("missing-reference", _resolve_reexport)
    app.connect("autodoc-process-docstring", _drop_type_docstrings, priority=100)
    app.connect("autodoc-process-docstring", _example_first, priority=50)  # before napoleon (500)
    app.connect("autodoc-process-bases", _public_bases)
    app.connect("doctree-resolved", _link_names)
