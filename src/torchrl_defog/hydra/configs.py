"""Hydra configs of the DeFog pieces, in TorchRL's ConfigStore groups and style.

Each config is a dataclass with a ``_target_`` naming the class or factory it builds, subclassing
TorchRL's base config of its group (``TransformConfig``, ``SamplerConfig``, ``StorageConfig``,
``ReplayBufferBaseConfig``, ``NetworkConfig``, ``ModelConfig``, ``LossConfig``,
``TrainerConfig``), so they compose with TorchRL's own (``GymEnvConfig``,
``TransformedEnvConfig``, ``ComposeConfig``, ``TensorDictReplayBufferConfig``, ...):

==================  ================================  =================================================
group               name                              builds
==================  ================================  =================================================
``transform``       ``frame_drop``                    :class:`~torchrl_defog.envs.FrameDropTransform`
``transform``       ``frame_delay``                   :class:`~torchrl_defog.envs.FrameDelayTransform`
``drop_process``    ``bernoulli``, ``markov``,        :class:`~torchrl_defog.BernoulliDrop`,
                    ``random_rate``, ``linear``       :class:`~torchrl_defog.MarkovDrop`,
                                                      :class:`~torchrl_defog.RandomRateDrop`,
                                                      :class:`~torchrl_defog.LinearDropRate` (sampler)
``sampler``         ``frame_drop``                    :class:`~torchrl_defog.data.FrameDropSampler`
``storage``         ``frame_drop``                    :class:`~torchrl_defog.data.FrameDropStorage`
``dataset``         ``minari``                        :func:`~torchrl_defog.data.load_dataset`
``replay_buffer``   ``defog``, ``transition``         :func:`~torchrl_defog.data.make_defog_buffer`,
                                                      :func:`~torchrl_defog.data.make_transition_buffer`
``network``         ``defog_transformer``             :class:`~torchrl_defog.DropSpanDecisionTransformer`
                    ``dt_transformer_config``         TorchRL's ``DecisionTransformer.DTConfig``
                    ``defog_actor``,                  :class:`~torchrl_defog.DeFogActor`,
                    ``online_defog_actor``            :class:`~torchrl_defog.OnlineDeFogActor`
``model``           ``defog_policy``                  :func:`~torchrl_defog.modules.make_defog_policy`
``loss``            ``dt``, ``online_dt``,            TorchRL's ``DTLoss``, ``OnlineDTLoss``;
                    ``discrete_dt``,                  :class:`~torchrl_defog.objectives.DiscreteDTLoss`,
                    ``reconstruction``                :class:`~torchrl_defog.objectives.ReconstructionLoss`
``trainer``         one per registered method         :class:`~torchrl_defog.hydra.MethodTrainer`
                    (``defog``, ``dt``, ``td3bc``,    (``train_run`` of that method)
                    ``td3bc_masked``, yours)
==================  ================================  =================================================

Keys are flat strings (``in_keys: [observation, return_to_go]``). The trainer configs are made
from the method registry (:func:`trainer_config_class`): their fields are the
:class:`~torchrl_defog.configs.RunConfig` fields the method reads (``Method.reads`` and the common
ones), so a field the method does not read is not there to set.

Examples:
    >>> from hydra.utils import instantiate
    >>> from torchrl_defog.hydra.configs import FrameDropTransformConfig, MarkovDropConfig
    >>> t = instantiate(FrameDropTransformConfig(process=MarkovDropConfig(0.2, 0.9), seed=0,
    ...                                          in_keys=["observation", "return_to_go"]))
    >>> type(t).__name__, t.in_keys, round(t.processes[0].drop_rate, 3)
    ('FrameDropTransform', ['observation', 'return_to_go'], 0.667)
"""
from __future__ import annotations

import dataclasses
import sys
import typing
from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional, Type

from omegaconf import MISSING
from torchrl.trainers.algorithms.configs.common import ConfigBase
from torchrl.trainers.algorithms.configs.data import ReplayBufferBaseConfig, SamplerConfig, StorageConfig
from torchrl.trainers.algorithms.configs.modules import NetworkConfig
from torchrl.trainers.algorithms.configs.objectives import LossConfig
from torchrl.trainers.algorithms.configs.trainers import TrainerConfig
from torchrl.trainers.algorithms.configs.transforms import TransformConfig

__all__ = [
    "BernoulliDropConfig", "MarkovDropConfig", "RandomRateDropConfig", "LinearDropRateConfig", "FrameDropTransformConfig",
    "FrameDelayTransformConfig", "FrameDropSamplerConfig", "FrameDropStorageConfig", "MinariDatasetConfig",
    "DeFogBufferConfig", "TransitionBufferConfig", "DTTransformerConfig", "DropSpanDecisionTransformerConfig",
    "DeFogActorConfig", "OnlineDeFogActorConfig", "DeFogPolicyConfig", "DTLossConfig", "OnlineDTLossConfig",
    "DiscreteDTLossConfig", "ReconstructionLossConfig", "MethodTrainerConfig", "trainer_config_class",
    "COMPONENTS",
]


def _observation():
    return ["observation"]


# -- drop processes ------------------------------------------------------------------------------
@dataclass
class DropProcessConfig(ConfigBase):
    """Base config of the drop processes (group ``drop_process``)."""

    def __post_init__(self) -> None:
        """Nothing to check before instantiation (the process checks its rates)."""


@dataclass
class BernoulliDropConfig(DropProcessConfig):
    """:class:`~torchrl_defog.BernoulliDrop`: each frame dropped with probability ``p``."""

    p: float = 0.5
    _target_: str = "torchrl_defog.drop.BernoulliDrop"


@dataclass
class MarkovDropConfig(DropProcessConfig):
    """:class:`~torchrl_defog.MarkovDrop`: bursts (the paper's Appendix C.2)."""

    p_keep_to_drop: float = 0.2
    p_drop_to_drop: float = 0.9
    _target_: str = "torchrl_defog.drop.MarkovDrop"


@dataclass
class RandomRateDropConfig(DropProcessConfig):
    """:class:`~torchrl_defog.RandomRateDrop`: a rate per trajectory (or per ``window`` steps)
    from ``U[low, high]``; in a ``FrameDropTransform``, a rate per episode and sub-env."""

    low: float = 0.0
    high: float = 1.0
    window: Optional[int] = None
    burst_length: Optional[float] = None
    _target_: str = "torchrl_defog.drop.RandomRateDrop"


@dataclass
class LinearDropRateConfig(DropProcessConfig):
    """:class:`~torchrl_defog.LinearDropRate`: a train-time rate rising from ``start`` to ``end``
    over ``n_updates`` mask draws (a sampler's ``drop_rate``; not for the env transform)."""

    start: float = 0.0
    end: float = 0.8
    n_updates: int = MISSING
    _target_: str = "torchrl_defog.drop.LinearDropRate"


# -- env transforms ------------------------------------------------------------------------------
@dataclass
class FrameDropTransformConfig(TransformConfig):
    """:class:`~torchrl_defog.envs.FrameDropTransform`: Bernoulli at ``drop_rate`` (a rate, or
    one per sub-env), or the ``process`` config given (``drop_process`` group). Put it right
    after ``TargetReturn`` with ``in_keys: [observation, return_to_go]``."""

    drop_rate: Any = 0.5
    process: Any = None
    in_keys: List[str] = field(default_factory=_observation)
    drop_span_key: str = "drop_span"
    dropped_key: str = "frame_dropped"
    max_drop_span: Optional[int] = None
    seed: Optional[int] = None
    stream_ids: Optional[List[int]] = None
    _target_: str = "torchrl_defog.envs.FrameDropTransform"
    _convert_: str = "all"


@dataclass
class FrameDelayTransformConfig(TransformConfig):
    """:class:`~torchrl_defog.envs.FrameDelayTransform`: each frame arrives up to ``max_delay``
    steps late (``delay_probs`` over 0..max_delay, uniform by default) or is lost (``drop_rate``)."""

    max_delay: int = 3
    in_keys: List[str] = field(default_factory=_observation)
    delay_probs: Optional[List[float]] = None
    drop_rate: float = 0.0
    delays: Optional[List[int]] = None
    drop_span_key: str = "drop_span"
    dropped_key: str = "frame_dropped"
    seed: int = 0
    _target_: str = "torchrl_defog.envs.FrameDelayTransform"
    _convert_: str = "all"


# -- data: dataset, sampler, storage, buffers ----------------------------------------------------
@dataclass
class MinariDatasetConfig(ConfigBase):
    """:func:`~torchrl_defog.data.load_dataset`: a Minari id (``defog/hopper/medium-v0``) or a
    dataset path, as the flat TED TensorDict the buffers read (group ``dataset``)."""

    dataset_id_or_path: str = MISSING
    root: Optional[str] = None
    env: Optional[str] = None
    download: bool = False
    _target_: str = "torchrl_defog.data.load_dataset"

    def __post_init__(self) -> None:
        """Nothing to check before instantiation (the loader checks the files)."""


@dataclass
class FrameDropSamplerConfig(SamplerConfig):
    """:class:`~torchrl_defog.data.FrameDropSampler`: ``[B, context_len]`` windows under a drop
    mask over the whole dataset, re-drawn every ``update_interval`` batches. Pair it with the
    ``storage=frame_drop`` config in a ``TensorDictReplayBufferConfig``."""

    context_len: int = MISSING
    drop_rate: Any = None
    process: Any = None
    update_interval: Optional[int] = 500
    fixed_mask: bool = False
    length_weighted: bool = True
    seed: Optional[int] = None
    transitions: bool = False
    device: Optional[str] = None
    max_delay: int = 0
    delay_probs: Optional[List[float]] = None
    _target_: str = "torchrl_defog.data.FrameDropSampler"
    _convert_: str = "all"


@dataclass
class FrameDropStorageConfig(StorageConfig):
    """:class:`~torchrl_defog.data.FrameDropStorage`: the dataset (``storage``: a ``dataset``
    config or a TensorDict passed to ``instantiate``) read at the last delivered frame."""

    storage: Any = MISSING
    observation_keys: List[str] = field(default_factory=_observation)
    placeholder: str = "last"
    noise_scale: float = 1.0
    drop_action: bool = False
    drop_next: bool = False
    device: str = "cpu"
    _target_: str = "torchrl_defog.data.FrameDropStorage"
    _convert_: str = "all"


@dataclass
class _BufferFields(ReplayBufferBaseConfig):
    data: Any = MISSING
    batch_size: int = MISSING
    drop_rate: Any = None
    process: Any = None
    update_interval: Optional[int] = 500
    length_weighted: bool = True
    seed: Optional[int] = None
    placeholder: str = "last"
    device: Optional[str] = None
    max_delay: int = 0
    delay_probs: Optional[List[float]] = None
    _convert_: str = "all"


@dataclass
class DeFogBufferConfig(_BufferFields):
    """:func:`~torchrl_defog.data.make_defog_buffer`: the whole train-time dropping buffer
    (``FrameDropSampler`` + ``FrameDropStorage``) over ``data`` (a ``dataset`` config)."""

    context_len: int = MISSING
    fixed_mask: bool = False
    noise_scale: float = 1.0
    drop_action: bool = False
    drop_next: bool = False
    observation_keys: List[str] = field(default_factory=_observation)
    prefetch: Optional[int] = None
    _target_: str = "torchrl_defog.data.make_defog_buffer"


@dataclass
class TransitionBufferConfig(_BufferFields):
    """:func:`~torchrl_defog.data.make_transition_buffer`: ``[B]`` agent-view transitions for
    transition losses (TD3+BC, IQL, CQL)."""

    _target_: str = "torchrl_defog.data.make_transition_buffer"


# -- networks, actors, policy ----------------------------------------------------------------------
@dataclass
class DTTransformerConfig(NetworkConfig):
    """TorchRL's ``DecisionTransformer.DTConfig`` (the GPT-2 trunk); defaults: the paper's
    MuJoCo trunk (hidden 512, 4 layers, 4 heads)."""

    n_embd: int = 512
    n_layer: int = 4
    n_head: int = 4
    n_inner: int = 2048
    activation: str = "relu"
    n_positions: int = 1024
    resid_pdrop: float = 0.1
    attn_pdrop: float = 0.1
    _target_: str = "torchrl.modules.DecisionTransformer.DTConfig"

    def __post_init__(self) -> None:
        """Nothing to check before instantiation."""


@dataclass
class _TrunkFields:
    state_dim: int = MISSING
    action_dim: int = MISSING
    max_drop_span: int = 1000
    max_timestep: Optional[int] = None
    rtg_scale: float = 1000.0
    device: Optional[str] = None


@dataclass
class DropSpanDecisionTransformerConfig(NetworkConfig, _TrunkFields):
    """:class:`~torchrl_defog.DropSpanDecisionTransformer`: TorchRL's Decision Transformer with
    the drop-span embedding (``config``: a ``DTTransformerConfig``)."""

    config: Any = field(default_factory=DTTransformerConfig)
    _target_: str = "torchrl_defog.modules.DropSpanDecisionTransformer"

    def __post_init__(self) -> None:
        """Nothing to check before instantiation."""


@dataclass
class DeFogActorConfig(NetworkConfig, _TrunkFields):
    """:class:`~torchrl_defog.DeFogActor` (deterministic, ``DTLoss``)."""

    transformer_config: Any = field(default_factory=DTTransformerConfig)
    aux_heads: bool = False
    _target_: str = "torchrl_defog.modules.DeFogActor"

    def __post_init__(self) -> None:
        """Nothing to check before instantiation."""


@dataclass
class OnlineDeFogActorConfig(DeFogActorConfig):
    """:class:`~torchrl_defog.OnlineDeFogActor` (Gaussian, ``OnlineDTLoss``: the paper's head)."""

    _target_: str = "torchrl_defog.modules.OnlineDeFogActor"


@dataclass
class DeFogPolicyConfig(ConfigBase):
    """:func:`~torchrl_defog.modules.make_defog_policy`: the ``ProbabilisticActor`` around a
    DeFog actor (``net``); ``drop_span_key: null`` gives a vanilla DT input. (Its keys are its
    own arguments, hence not TorchRL's ``ModelConfig`` with ``in_keys`` / ``out_keys``.)"""

    _partial_: bool = False
    net: Any = MISSING
    observation_key: str = "observation"
    action_key: str = "action"
    return_to_go_key: str = "return_to_go"
    drop_span_key: Optional[str] = "drop_span"
    timestep_key: Optional[str] = "timestep"
    mask_key: Optional[str] = None
    out_action_key: str = "action"
    _target_: str = "torchrl_defog.modules.make_defog_policy"

    def __post_init__(self) -> None:
        """Nothing to check before instantiation."""


# -- losses ----------------------------------------------------------------------------------------
@dataclass
class _ActorLossConfig(LossConfig):
    actor_network: Any = MISSING
    reduction: Optional[str] = None


@dataclass
class DTLossConfig(_ActorLossConfig):
    """TorchRL's ``DTLoss`` (deterministic DeFog / DT actors)."""

    loss_function: str = "l2"
    _target_: str = "torchrl.objectives.DTLoss"


@dataclass
class OnlineDTLossConfig(_ActorLossConfig):
    """TorchRL's ``OnlineDTLoss`` (Gaussian actors: NLL + entropy); the project's runs use
    ``alpha_init=0.1`` and ``target_entropy=-action_dim`` (TorchRL's sota odt values)."""

    alpha_init: float = 0.1
    min_alpha: Optional[float] = None
    max_alpha: Optional[float] = None
    fixed_alpha: bool = False
    target_entropy: Any = "auto"
    samples_mc_entropy: int = 1
    _target_: str = "torchrl.objectives.OnlineDTLoss"


@dataclass
class DiscreteDTLossConfig(_ActorLossConfig):
    """:class:`~torchrl_defog.objectives.DiscreteDTLoss` (cross-entropy, Atari)."""

    label_smoothing: float = 0.0
    _target_: str = "torchrl_defog.objectives.DiscreteDTLoss"


@dataclass
class ReconstructionLossConfig(_ActorLossConfig):
    """:class:`~torchrl_defog.objectives.ReconstructionLoss` (Appendix C.1 auxiliary heads)."""

    state_coef: float = 1.0
    return_coef: float = 1.0
    loss_function: str = "l2"
    _target_: str = "torchrl_defog.objectives.ReconstructionLoss"


# -- trainers: one per registered method -----------------------------------------------------------
@dataclass
class MethodTrainerConfig(TrainerConfig):
    """Base of the ``trainer=<method>`` configs: ``out_dir`` (the run directory), ``resume``
    (``auto``: continue when the directory holds the run's checkpoint), ``progress``; the
    subclass made by :func:`trainer_config_class` adds the method's fields.

    Those fields are the run's values, ``RunConfig``'s defaults until set; ``preset`` gives the
    fields the method does not read and is the baseline of ``Method.check_fields``, it does not
    fill the others. The entry point's ``method=<name>`` option is this config with every field
    interpolated from the ``preset=<name>`` sections (``lr: ${optim.lr}``)."""

    method: str = MISSING
    out_dir: str = MISSING
    resume: Any = "auto"
    progress: bool = False
    _target_: str = "torchrl_defog.hydra.trainers.MethodTrainer"
    _convert_: str = "all"


_TRAINER_CLASSES: Dict[str, type] = {}


def _class_name(method: str) -> str:
    return "".join(p.capitalize() for p in method.replace("-", "_").split("_")) + "TrainerConfig"


def trainer_config_class(method: str) -> Type[MethodTrainerConfig]:
    """The ``trainer=<method>`` config class of a registered method: :class:`MethodTrainerConfig`
    with one field per :class:`~torchrl_defog.configs.RunConfig` field the method reads
    (``Method.all_reads``), typed and defaulted as ``RunConfig``. Made once per method and kept
    as an attribute of this module (so that launchers can pickle it).

    Examples:
        >>> cls = trainer_config_class("dt")
        >>> fields = cls.__dataclass_fields__
        >>> cls.__name__, "lr" in fields, "drop_rate" in fields
        ('DtTrainerConfig', True, False)
    """
    from ..configs import RunConfig
    from ..trainers.algorithms import get_method

    if method in _TRAINER_CLASSES:
        return _TRAINER_CLASSES[method]
    m = get_method(method)
    hints = typing.get_type_hints(RunConfig)
    defaults = RunConfig(method=method)
    specs = []
    for f in dataclasses.fields(RunConfig):
        if f.name in m.all_reads(defaults) and f.name != "method":
            value = getattr(defaults, f.name)
            default = field(default_factory=lambda v=value: list(v)) if isinstance(value, tuple) else value
            specs.append((f.name, hints[f.name], default if isinstance(default, dataclasses.Field) else field(default=default)))
    name = _class_name(method)
    cls = dataclasses.make_dataclass(
        name, [("method", str, field(default=method))] + specs, bases=(MethodTrainerConfig,),
        namespace={"__doc__": f"``trainer={method}``: a {type(m).__name__} run (fields: the RunConfig fields it reads)."},
    )
    cls.__module__ = __name__
    setattr(sys.modules[__name__], name, cls)
    _TRAINER_CLASSES[method] = cls
    return cls


#: (group, name, config class) of the fixed components (the trainers come from the registry).
COMPONENTS = (
    ("transform", "frame_drop", FrameDropTransformConfig),
    ("transform", "frame_delay", FrameDelayTransformConfig),
    ("drop_process", "bernoulli", BernoulliDropConfig),
    ("drop_process", "markov", MarkovDropConfig),
    ("drop_process", "random_rate", RandomRateDropConfig),
    ("drop_process", "linear", LinearDropRateConfig),
    ("sampler", "frame_drop", FrameDropSamplerConfig),
    ("storage", "frame_drop", FrameDropStorageConfig),
    ("dataset", "minari", MinariDatasetConfig),
    ("replay_buffer", "defog", DeFogBufferConfig),
    ("replay_buffer", "transition", TransitionBufferConfig),
    ("network", "dt_transformer_config", DTTransformerConfig),
    ("network", "defog_transformer", DropSpanDecisionTransformerConfig),
    ("network", "defog_actor", DeFogActorConfig),
    ("network", "online_defog_actor", OnlineDeFogActorConfig),
    ("model", "defog_policy", DeFogPolicyConfig),
    ("loss", "dt", DTLossConfig),
    ("loss", "online_dt", OnlineDTLossConfig),
    ("loss", "discrete_dt", DiscreteDTLossConfig),
    ("loss", "reconstruction", ReconstructionLossConfig),
)
