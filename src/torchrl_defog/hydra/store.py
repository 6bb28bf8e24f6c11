"""``register()``: everything :mod:`torchrl_defog.hydra` puts into Hydra's ``ConfigStore``.

Examples:
    >>> from hydra.core.config_store import ConfigStore
    >>> from torchrl_defog.hydra import register
    >>> cs = register()
    >>> cs is ConfigStore.instance(), register() is cs    # idempotent
    (True, True)
    >>> sorted(n[:-5] for n in cs.list("trainer") if n[:-5] in ("defog", "dt", "td3bc",
    ...                                                         "td3bc_masked"))
    ['defog', 'dt', 'td3bc', 'td3bc_masked']
    >>> "frame_drop.yaml" in cs.list("transform"), "tiny.yaml" in cs.list("preset")
    (True, True)
"""
from __future__ import annotations

import warnings
from typing import Set

from hydra.core.config_store import ConfigStore
from omegaconf import OmegaConf

__all__ = ["register", "RESOLVER"]

#: the resolver naming default run directories (``${defog.run_suffix:${hydra:overrides.task}}``)
RESOLVER = "defog.run_suffix"

_stored: Set[str] = set()


def _once(key: str) -> bool:
    if key in _stored:
        return False
    _stored.add(key)
    return True


def register() -> ConfigStore:
    """Store the DeFog configs in Hydra's ``ConfigStore`` (after TorchRL's own): the components
    in TorchRL's groups (:data:`~torchrl_defog.hydra.configs.COMPONENTS`), ``trainer=<method>``
    and ``method=<method>`` for every registered method, ``preset=<name>`` for every preset, the
    entry point's schema ``defog_schema`` and the ``defog.run_suffix`` resolver. Idempotent;
    methods and presets registered since the last call are added. Returns the ``ConfigStore``.

    Examples:
        >>> from hydra.utils import instantiate
        >>> cs = register()
        >>> node = cs.load("transform/frame_drop.yaml").node
        >>> node.in_keys = ["observation", "return_to_go"]
        >>> type(instantiate(node, seed=0)).__name__
        'FrameDropTransform'
    """
    import torchrl.trainers.algorithms.configs  # noqa: F401  (TorchRL's groups first)

    from ..configs import METHODS, PRESETS
    from .configs import COMPONENTS, trainer_config_class
    from .schema import DeFogRunSchema, method_node, preset_node, run_dir_suffix

    cs = ConfigStore.instance()
    if _once("components"):
        for group, name, node in COMPONENTS:
            cs.store(group=group, name=name, node=node)
        cs.store(name="defog_schema", node=DeFogRunSchema)
        if not OmegaConf.has_resolver(RESOLVER):
            OmegaConf.register_new_resolver(RESOLVER, run_dir_suffix)
    torchrl_trainers = {n[: -len(".yaml")] for n in cs.list("trainer")} - {m for m in METHODS if f"trainer:{m}" in _stored}
    for method in METHODS:
        if not _once(f"trainer:{method}"):
            continue
        if method in torchrl_trainers:
            warnings.warn(f"method {method!r} has the name of TorchRL's trainer={method}: left out of the trainer group "
                          f"(method={method} still selects it)", stacklevel=2)
        else:
            cs.store(group="trainer", name=method, node=trainer_config_class(method))
        cs.store(group="method", name=method, node=method_node(method), package="trainer")
    for name in PRESETS:
        if _once(f"preset:{name}"):
            cs.store(group="preset", name=name, node=preset_node(name), package="_global_")
    return cs
