"""The layout of the entry point's config, and back to a :class:`~torchrl_defog.configs.RunConfig`.

``python -m torchrl_defog.hydra`` composes one config: the ``preset`` group (one option per
:data:`~torchrl_defog.configs.PRESETS` entry, made here from it), the ``method`` group (one
option per registered method: that method's ``trainer`` config, its fields interpolated from
the sections below), and TorchRL-style sections holding the
:class:`~torchrl_defog.configs.RunConfig` fields. :data:`FIELD_PATHS` is the mapping (field ->
path); fields not in a section stay at the top level (``seed``, ``device``, ...):

=================  ====================================================================================
section            keys (RunConfig field where it differs)
=================  ====================================================================================
``env``            ``name`` (env), ``level``, ``target_return``
``replay_buffer``  ``dataset``, ``dataset_root``, ``batch_size``
``sampler``        ``drop_rate``, ``drop_rate_start``, ``markov_drop``, ``drop_rate_range``,
                   ``drop_rate_window``, ``max_delay``, ``update_interval``, ``length_weighted``
``network``        ``hidden``, ``n_layer``, ``n_head``, ``context_len``, ``dropout``, ``head``,
                   ``max_drop_span``, ``timestep_embedding``, ``max_timestep``, ``rtg_scale``
``optim``          ``lr``, ``weight_decay``, ``warmup_steps``, ``grad_clip``, ``steps``
``finetune``       ``steps``, ``drop_rate``, ``drop_rate_range``, ``train`` (``finetune_*``)
``online``         ``steps``, ``lr``, ``drop_rate``, ... (``online_*``)
``td3bc``          ``alpha``, ``tau``, ``lr``, ``batch_size``, ... (``td3bc_*``)
``eval``           ``drop_rates``, ``episodes``, ``max_steps``, ``every`` (``eval_*``)
``logger``         ``backend`` (logger), ``log_every``
=================  ====================================================================================

Examples:
    >>> from torchrl_defog.hydra.schema import FIELD_PATHS
    >>> tuple(FIELD_PATHS[f] for f in ("lr", "finetune_drop_rate", "env", "seed"))
    ('optim.lr', 'finetune.drop_rate', 'env.name', 'seed')
"""
from __future__ import annotations

import dataclasses
import re
import sys
import typing
from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional, Tuple

from omegaconf import MISSING, DictConfig, OmegaConf

__all__ = [
    "FIELD_PATHS", "PATH_FIELDS", "SECTIONS", "DeFogRunSchema", "DropSweepConfig", "preset_node", "method_node",
    "run_config", "ConfigError", "readers", "run_dir_suffix", "DIR_EXCLUDE",
]

# (section, fields): a tuple keeps the field names; a str strips that prefix; a dict names the keys
SECTIONS = (
    ("env", {"name": "env", "level": "level", "target_return": "target_return"}),
    ("replay_buffer", {"dataset": "dataset", "dataset_root": "dataset_root", "batch_size": "batch_size"}),
    ("sampler", ("drop_rate", "drop_rate_start", "markov_drop", "drop_rate_range", "drop_rate_window", "max_delay",
                 "update_interval", "length_weighted")),
    ("network", ("hidden", "n_layer", "n_head", "context_len", "dropout", "head", "max_drop_span",
                 "timestep_embedding", "max_timestep", "rtg_scale")),
    ("optim", ("lr", "weight_decay", "warmup_steps", "grad_clip", "steps")),
    ("finetune", "finetune_"),
    ("online", "online_"),
    ("td3bc", "td3bc_"),
    ("eval", "eval_"),
    ("logger", {"backend": "logger", "log_every": "log_every"}),
)


def _expand() -> Dict[str, Dict[str, str]]:
    """section -> {key: RunConfig field}, in the order of :data:`SECTIONS`."""
    from ..configs import RunConfig

    names = [f.name for f in dataclasses.fields(RunConfig)]
    out = {}
    for section, spec in SECTIONS:
        if isinstance(spec, str):
            spec = {n[len(spec):]: n for n in names if n.startswith(spec)}
        elif not isinstance(spec, dict):
            spec = {n: n for n in spec}
        out[section] = dict(spec)
    return out


def _field_paths() -> Dict[str, str]:
    from ..configs import RunConfig

    out = {name: f"{section}.{key}" for section, spec in _expand().items() for key, name in spec.items()}
    return {f.name: out.get(f.name, f.name) for f in dataclasses.fields(RunConfig) if f.name != "method"}


#: RunConfig field -> its path in the entry point's config (``method`` is the ``method`` group).
FIELD_PATHS: Dict[str, str] = _field_paths()
#: path -> RunConfig field
PATH_FIELDS: Dict[str, str] = {p: n for n, p in FIELD_PATHS.items()}


class ConfigError(ValueError):
    """A config the run cannot take: one line naming the key and what it accepts."""


def readers(name: str, cfg=None) -> List[str]:
    """The registered methods that read RunConfig field ``name``."""
    from ..configs import METHODS, RunConfig

    cfg = cfg if cfg is not None else RunConfig()
    return [m for m, obj in METHODS.items() if name in obj.all_reads(cfg)]


def _paths_in(message: str) -> str:
    """``message`` with the RunConfig field names it names (``lr must ...``, ``does not read
    lr (``) written as their config paths (``optim.lr``)."""
    moved = sorted((n for n, p in FIELD_PATHS.items() if p != n), key=len, reverse=True)
    pattern = re.compile(r"(?<![\w.])(" + "|".join(moved) + r")\b(?=( must| \(| expects))")
    return pattern.sub(lambda m: FIELD_PATHS[m.group(1)], message)


# -- the schema: sections of typed fields, made from RunConfig --------------------------------------
def _section_class(section: str, fields_: Dict[str, str]):
    from ..configs import RunConfig

    hints, defaults = typing.get_type_hints(RunConfig), RunConfig()
    specs = []
    for key, name in fields_.items():
        value = getattr(defaults, name)
        default = field(default_factory=lambda v=value: list(v)) if isinstance(value, tuple) else field(default=value)
        specs.append((key, hints[name], default))
    name = "".join(p.capitalize() for p in section.split("_")) + "Section"
    cls = dataclasses.make_dataclass(name, specs, namespace={"__doc__": f"The ``{section}`` section (RunConfig fields)."})
    cls.__module__ = __name__
    setattr(sys.modules[__name__], name, cls)
    return cls


@dataclass
class DropSweepConfig:
    """After training, the return-versus-test-drop-rate sweep of the run's agents (the Figure 3
    grid): each agent's ``DropRateSweep`` goes to ``<run dir>/sweeps/<agent>.json`` (and
    ``.csv``), as ``defog eval NAME=CKPT --out <run dir>/sweeps`` writes it.

    ``label``: the agent name of ``final.pt`` (None: ``labels[method]``, else the method name);
    a method with a freeze-trunk stage also yields ``"<label> (main)"`` from ``main.pt``.
    ``drop_rates`` None: the run's ``eval.drop_rates``. The evaluation seed is
    ``seed_offset + seed``.
    """

    enabled: bool = False
    drop_rates: Optional[List[float]] = None
    episodes: int = 10
    max_steps: int = 1000
    seed_offset: int = 1000
    workers: Optional[int] = None
    label: Optional[str] = None
    labels: Dict[str, str] = field(default_factory=lambda: {
        "defog": "DeFog", "dt": "DT", "td3bc": "TD3+BC", "td3bc_masked": "TD3+BC (masked)"})


def _per_method() -> Dict[str, List[str]]:
    """``{method: []}`` for every registered method (``per_method.dt=[optim.steps=10]`` then
    needs no ``+``)."""
    from ..configs import METHODS

    return {m: [] for m in METHODS}


def _schema_class():
    from ..configs import RunConfig

    hints, defaults = typing.get_type_hints(RunConfig), RunConfig()
    specs: List[Tuple[str, Any, Any]] = []
    for section, fields_ in _expand().items():
        cls = _section_class(section, fields_)
        specs.append((section, cls, field(default_factory=cls)))
    for name, path in FIELD_PATHS.items():
        if "." not in path:
            specs.append((name, hints[name], field(default=getattr(defaults, name))))
    specs += [
        ("trainer", Any, field(default=MISSING)),
        ("resume", Any, field(default="auto")),
        ("progress", bool, field(default=False)),
        ("unread_fields", str, field(default="auto")),
        ("collect_missing", bool, field(default=False)),
        ("per_method", Dict[str, List[str]], field(default_factory=_per_method)),
        ("drop_sweep", DropSweepConfig, field(default_factory=DropSweepConfig)),
    ]
    cls = dataclasses.make_dataclass("DeFogRunSchema", specs, namespace={"__doc__": (
        "The entry point's config: the RunConfig sections (FIELD_PATHS), the method's ``trainer`` node, "
        "``resume`` (auto | true | false), ``progress``, ``unread_fields`` (auto | error | reset), "
        "``collect_missing`` (make a missing dataset), ``per_method`` (overrides ``path=value`` for the runs of a "
        "method, applied last) "
        "and ``drop_sweep``.")})
    cls.__module__ = __name__
    return cls


#: The structured schema of the entry point's config (stored as ``defog_schema``).
DeFogRunSchema = _schema_class()


def _plain(value):
    return list(value) if isinstance(value, tuple) else value


def preset_node(name: str) -> dict:
    """The ``preset=<name>`` option (global package): the fields of ``PRESETS[name]`` that differ
    from the schema's defaults (``RunConfig``'s), at their paths; composed over the schema, every
    field has the preset's value.

    Examples:
        >>> node = preset_node("tiny")
        >>> node["preset"], node["optim"]["steps"], node["network"]["hidden"]
        ('tiny', 20, 16)
        >>> node["eval"]["drop_rates"]
        [0.0, 0.8]
        >>> "td3bc" in node   # the defaults' values
        False
    """
    from ..configs import PRESETS, RunConfig

    cfg, defaults = PRESETS[name], RunConfig()
    node: Dict[str, Any] = {}
    for fname, path in FIELD_PATHS.items():
        value = _plain(getattr(cfg, fname))
        if value == _plain(getattr(defaults, fname)):
            continue
        if "." in path:
            section, key = path.split(".", 1)
            node.setdefault(section, {})[key] = value
        else:
            node[path] = value
    return node


def method_node(method: str) -> DictConfig:
    """The ``method=<name>`` option: the method's ``trainer`` config (package ``trainer``) with
    every field it reads interpolated from the sections (``lr: ${optim.lr}``).

    Examples:
        >>> node = method_node("dt")
        >>> node.method, OmegaConf.to_container(node)["lr"], "drop_rate" in node
        ('dt', '${optim.lr}', False)
    """
    from .configs import trainer_config_class

    cls = trainer_config_class(method)
    node = OmegaConf.structured(cls)
    for f in dataclasses.fields(cls):
        if f.name in FIELD_PATHS:
            node[f.name] = "${" + FIELD_PATHS[f.name] + "}"
    node.resume = "${resume}"
    node.progress = "${progress}"
    return node


# -- back to a RunConfig ----------------------------------------------------------------------------
def _values(cfg: DictConfig) -> Dict[str, Any]:
    out = {}
    for name, path in FIELD_PATHS.items():
        value = OmegaConf.select(cfg, path, throw_on_missing=True)
        out[name] = OmegaConf.to_container(value, resolve=True) if OmegaConf.is_config(value) else value
    return out


def _with_per_method(cfg: DictConfig, method: str) -> DictConfig:
    """``cfg`` with ``per_method[method]``'s ``path=value`` items applied (typed by the schema)."""
    import copy

    from hydra.core.override_parser.overrides_parser import OverridesParser

    items = list(cfg.per_method.get(method) or [])
    if not items:
        return cfg
    cfg = copy.deepcopy(cfg)
    parser = OverridesParser.create()
    for item in items:
        try:
            o = parser.parse_override(str(item))
        except Exception as err:
            raise ConfigError(f"per_method.{method}: {item!r} is not a path=value override ({' '.join(str(err).split())})") from None
        if o.key_or_group not in PATH_FIELDS:
            raise ConfigError(f"per_method.{method}: unknown key {o.key_or_group!r}; keys: {', '.join(sorted(PATH_FIELDS))}")
        try:
            OmegaConf.update(cfg, o.key_or_group, o.value(), merge=False)
        except Exception as err:
            raise ConfigError(f"per_method.{method}: {item!r}: {' '.join(str(err).split()[:12])}") from None
    return cfg


def run_config(cfg: DictConfig, *, unread: str = "error"):
    """``(RunConfig, reset)`` of a composed entry-point config.

    The preset's values with the sections on top (and ``per_method[method]``, applied last);
    ``unread="error"``: a field the method does not read set away from the preset raises
    :class:`ConfigError` (``Method.check_fields``, the path named, and the methods that read it);
    ``unread="reset"`` (grids): such fields go back to the preset's values and ``reset`` names
    their paths (:func:`~torchrl_defog.trainers.algorithms.for_method`).

    Examples:
        >>> from hydra import compose, initialize_config_module
        >>> from torchrl_defog.hydra import register
        >>> _ = register()
        >>> with initialize_config_module("torchrl_defog.hydra.conf", version_base="1.3"):
        ...     cfg = compose("defog", ["preset=tiny", "method=td3bc", "optim.lr=0.01"])
        >>> run_config(cfg, unread="reset")[1]
        ['optim.lr']
        >>> run_config(cfg)
        Traceback (most recent call last):
        ...
        torchrl_defog.hydra.schema.ConfigError: method 'td3bc' does not read optim.lr (set to
        0.01, preset/default 0.0001): leave it at 0.0001 or choose a method that reads it:
        defog, dt
    """
    from ..configs import PRESETS, RunConfig
    from ..trainers.algorithms import for_method, get_method

    if unread not in ("error", "reset"):
        raise ConfigError(f"unread_fields must be auto, error or reset, got {unread!r}")
    method = cfg.trainer.method
    values = _values(_with_per_method(cfg, method))
    preset = values["preset"]
    try:
        base = PRESETS[preset] if preset is not None else RunConfig(method=method)
        run = base.replace(**values, method=method)
    except KeyError:
        raise ConfigError(f"unknown preset {preset!r}; choose one of: {', '.join(sorted(PRESETS))}") from None
    except (TypeError, ValueError) as err:
        raise ConfigError(_paths_in(str(err))) from None
    if unread == "reset":
        run, reset = for_method(run, method)
        return run, [FIELD_PATHS[n] for n in reset]
    try:
        get_method(method).check_fields(run)
    except ValueError as err:
        found = re.search(r"does not read (\w+)", str(err))
        who = readers(found.group(1), run) if found else []
        raise ConfigError(_paths_in(str(err)) + (f": {', '.join(who)}" if who else "")) from None
    return run, []


# -- run directories ----------------------------------------------------------------------------------
#: override keys (or sections) left out of the run directory's name: they choose the directory
#: (``preset``, ``method``, ``seed``), or do not change what is trained or are places
DIR_EXCLUDE = ("preset", "method", "seed", "experiment", "resume", "progress", "unread_fields", "collect_missing",
               "drop_sweep", "per_method", "num_threads", "replay_buffer.dataset_root", "logger.backend")


def run_dir_suffix(overrides) -> str:
    """``"/key-value,..."`` of the task overrides that name a run (sorted; see
    :data:`DIR_EXCLUDE`), ``""`` when there are none: the tail of the default run directory
    ``outputs/<preset>/<method>/seed<seed>`` (resolver ``defog.run_suffix``). No ``=`` (as
    ``defog eval NAME=CKPT`` reads it) or ``/`` in the names.

    Examples:
        >>> run_dir_suffix(["method=dt", "seed=1", "optim.lr=1e-4",
        ...                 "replay_buffer.dataset_root=/d", "drop_sweep.enabled=true"])
        '/optim.lr-1e-4'
        >>> run_dir_suffix(["preset=tiny"])
        ''
    """
    items = []
    for item in overrides or ():
        text = str(item).lstrip("+~")
        key = text.split("=", 1)[0]
        if key in DIR_EXCLUDE or key.split(".", 1)[0] in DIR_EXCLUDE:
            continue
        items.append(text.replace("=", "-", 1).replace("=", "_").replace("/", "_").replace(" ", ""))
    return "/" + ",".join(sorted(items)) if items else ""
