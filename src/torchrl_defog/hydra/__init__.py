"""torchrl_defog.hydra: DeFog in TorchRL's Hydra config system, and a Hydra entry point.

Needs ``hydra-core`` (``pip install 'torchrl_defog[hydra]'``; ``hydra-submitit-launcher`` for the
``submitit_local`` / ``submitit_slurm`` launchers). Nothing else in :mod:`torchrl_defog`
imports Hydra.

- :func:`register` (called on import, idempotent) stores the configs in Hydra's ``ConfigStore``,
  in TorchRL's groups: ``transform=frame_drop`` / ``frame_delay``, ``sampler=frame_drop``,
  ``storage=frame_drop``, ``replay_buffer=defog`` / ``transition``, ``network=defog_actor`` /
  ``online_defog_actor`` / ``defog_transformer``, ``model=defog_policy``, ``loss=dt`` /
  ``online_dt`` / ..., ``drop_process=bernoulli`` / ``markov``, and ``trainer=<method>`` for
  every method of the registry (:mod:`.configs`);
- ``python -m torchrl_defog.hydra`` (:func:`main`, the ``defog-hydra`` command): one run, or a
  grid with ``-m``, composed from ``preset=<name>`` (one option per preset), ``method=<name>``
  and TorchRL-style overrides (``optim.lr=1e-4``; the mapping is :data:`FIELD_PATHS`); the run
  directory is Hydra's, a rerun continues it (:mod:`.app`, ``docs/guides/hydra.md``);
- :func:`run_config`: a composed config back to the :class:`~torchrl_defog.configs.RunConfig`
  ``defog train`` would build for the same settings.

Examples:
    >>> from hydra import compose, initialize_config_module
    >>> from torchrl_defog.hydra import run_config
    >>> with initialize_config_module("torchrl_defog.hydra.conf", version_base="1.3"):
    ...     cfg = compose("defog", ["preset=tiny", "method=dt", "seed=2", "optim.lr=1e-4"])
    >>> run, _ = run_config(cfg)
    >>> run.method, run.seed, run.lr, run.preset, cfg.trainer.lr
    ('dt', 2, 0.0001, 'tiny', 0.0001)
"""
from __future__ import annotations

try:
    import hydra  # noqa: F401
except ImportError as err:  # pragma: no cover - the extra is not installed
    raise ImportError("torchrl_defog.hydra needs hydra-core: pip install 'torchrl_defog[hydra]'") from err

from .app import main
from .configs import COMPONENTS, MethodTrainerConfig, trainer_config_class
from .schema import FIELD_PATHS, ConfigError, run_config
from .store import register
from .trainers import MethodTrainer, RunDirError

__all__ = ["register", "main", "run_config", "FIELD_PATHS", "ConfigError", "MethodTrainer", "MethodTrainerConfig",
           "RunDirError", "trainer_config_class", "COMPONENTS"]

register()
