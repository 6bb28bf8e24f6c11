"""DeFog actors: TorchRL's ``DTActor`` / ``OnlineDTActor`` heads on a drop-span Decision Transformer."""
from __future__ import annotations

import dataclasses
from collections.abc import Mapping

import torch
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torch import nn
from torchrl.data import TensorSpec
from torchrl.modules import DecisionTransformer, ProbabilisticActor, TanhDelta, TanhNormal

from .transformer import DropSpanDecisionTransformer

__all__ = ["DeFogActor", "OnlineDeFogActor", "make_defog_policy"]


def _orthogonal_init(m: nn.Module) -> None:
    # the init TorchRL's DT actors give their heads
    if isinstance(m, nn.Linear):
        nn.init.orthogonal_(m.weight.data)
        if m.bias is not None:
            m.bias.data.fill_(0.0)


#: the normalisation keywords of :class:`DropSpanDecisionTransformer` that ``normalize=False`` fixes
_NORM_KWARGS = ("obs_loc", "obs_scale", "rtg_scale")


def _blank_slots(observation: torch.Tensor, action: torch.Tensor, return_to_go: torch.Tensor) -> torch.Tensor:
    """Bool ``[*batch, K]``: the slots whose observation, action and return-to-go are all exactly
    zero, i.e. the old context TorchRL's ``DecisionTransformerInferenceWrapper`` masks (and
    ``CatFrames(padding="constant")`` pads with)."""
    lead = return_to_go.ndim - 1
    blank = (return_to_go == 0).all(-1) & (action == 0).all(-1)
    return blank & (observation.flatten(lead) == 0).all(-1)


class _DeFogActorBase(nn.Module):
    """Builds ``self.transformer`` (a :class:`DropSpanDecisionTransformer`) and the aux heads.

    Outputs are fp32 whatever the compute precision (under bf16 autocast the heads run in bf16
    and are cast back), so TorchRL's losses reduce in fp32.
    """

    #: :class:`~torchrl_defog.trainers.OfflineTrainer` ``compile=True`` compiles these modules
    _defog_compilable = True
    #: zero the drop span of blank slots (observation, action and return-to-go all zero: the
    #: context TorchRL's ``DecisionTransformerInferenceWrapper`` masks); see :class:`DeFogActor`
    mask_blank_spans: bool = False

    def __init__(
        self,
        state_dim: int,
        action_dim: int,
        transformer_config: dict | DecisionTransformer.DTConfig | None = None,
        *,
        aux_heads: bool = False,
        normalize: bool = True,
        device: torch.device | None = None,
        **model_kwargs,
    ):
        super().__init__()
        if not normalize:
            given = [name for name in _NORM_KWARGS if name in model_kwargs]
            if given:
                raise ValueError(
                    f"normalize=False (the TorchRL pipeline: the env scales rewards and observations) "
                    f"keeps no normalisation in the model; drop {given}."
                )
            model_kwargs["rtg_scale"] = 1.0
        self.normalize = bool(normalize)
        if transformer_config is None:
            transformer_config = self.default_config()
        if isinstance(transformer_config, DecisionTransformer.DTConfig):
            transformer_config = dataclasses.asdict(transformer_config)
        self.transformer = DropSpanDecisionTransformer(
            state_dim, action_dim, transformer_config, device=device, **model_kwargs
        )
        self.aux_heads = bool(aux_heads)
        if self.aux_heads:
            h = transformer_config["n_embd"]
            self.aux_state_head = nn.Linear(h, state_dim, device=device)
            self.aux_return_head = nn.Linear(h, 1, device=device)
        self._build_heads(action_dim, device)

    def _build_heads(self, action_dim: int, device) -> None:
        raise NotImplementedError

    def _heads(self, hidden: torch.Tensor):
        raise NotImplementedError

    def forward_at(self, observation, action, return_to_go, drop_span=None, timestep=None, mask=None, *,
                   position: torch.Tensor):
        """The action-distribution parameters at slot ``position`` (int64 ``[*batch]``) of each
        context only (``forward(...)`` read at that slot, without aux outputs), computing the
        last block for that one state token: one action per env step."""
        drop_span = self._masked_span(observation, action, return_to_go, drop_span)
        hidden = self.transformer.tokens(observation, action, return_to_go, drop_span, timestep, mask, position=position)
        return self._heads(hidden)

    def _masked_span(self, observation, action, return_to_go, drop_span):
        """``drop_span`` with 0 at blank slots (if :attr:`mask_blank_spans`); branch-free."""
        if drop_span is None or not self.mask_blank_spans:
            return drop_span
        lead = return_to_go.shape[:-1]
        if action.shape[:-1] != lead or observation.shape[: len(lead)] != lead or drop_span.shape != (*lead, 1):
            return drop_span  # wrong shapes: the model's input checks say which
        blank = _blank_slots(observation, action, return_to_go).unsqueeze(-1)
        return torch.where(blank, torch.zeros_like(drop_span), drop_span)

    def _features(self, observation, action, return_to_go, drop_span, timestep, mask):
        """State-token features and, with aux heads, next (normalised) state / rtg predictions."""
        drop_span = self._masked_span(observation, action, return_to_go, drop_span)
        if not self.aux_heads:  # the action head reads the state tokens only
            return self.transformer.tokens(observation, action, return_to_go, drop_span, timestep, mask,
                                           state_only=True), ()
        x = self.transformer.tokens(observation, action, return_to_go, drop_span, timestep, mask)
        # as in the DT paper, the action token a_t predicts s_{t+1} and g_{t+1}
        action_tokens = x[..., 2, :]
        return x[..., 1, :], (
            self.aux_state_head(action_tokens).float(), self.aux_return_head(action_tokens).float()
        )

    @classmethod
    def default_config(cls) -> DecisionTransformer.DTConfig:
        """The paper's MuJoCo trunk (hidden 512, 4 layers, 4 heads), as TorchRL's actors."""
        return DecisionTransformer.DTConfig(
            n_embd=512,
            n_layer=4,
            n_head=4,
            n_inner=2048,
            activation="relu",
            n_positions=1024,
            resid_pdrop=0.1,
            attn_pdrop=0.1,
        )


class DeFogActor(_DeFogActorBase):
    """Deterministic DeFog actor, the drop-span counterpart of :class:`torchrl.modules.DTActor`.

    Same attributes as ``DTActor`` (``transformer``, ``action_layer``), so a ``DTActor`` state dict
    loads (:func:`~torchrl_defog.modules.load_vanilla_dt_state_dict`). Returns the action
    parameter read from the state token at each step (feed it to ``TanhDelta`` in a
    :class:`~torchrl.modules.ProbabilisticActor`, as TorchRL's dt script, and train with
    :class:`~torchrl.objectives.DTLoss`). This is what the authors' MuJoCo code trains.

    Args:
        state_dim (int): observation size.
        action_dim (int): action size.
        transformer_config (DecisionTransformer.DTConfig or dict, optional): GPT-2 config.
            Defaults to :meth:`default_config` (the paper's 512 / 4 layers / 4 heads).

    Keyword Args:
        aux_heads (bool): add next-state and next-return-to-go heads on the action tokens (the
            paper's Appendix C.1 reconstruction ablation); forward then also returns their
            (normalised) predictions. Defaults to ``False``.
        normalize (bool): ``True`` (default): the model normalises its inputs
            (``(observation - obs_loc) / obs_scale``, ``return_to_go / rtg_scale``, default
            ``rtg_scale=1000``); callers pass raw values, as this package's pipeline does.
            ``False``: the **TorchRL pipeline** mode, for envs and buffers that already
            normalise (TorchRL's dt / odt scripts: ``RewardScaling(0.001)`` before
            ``TargetReturn`` and an ``ObservationNorm``): no normalisation in the model
            (``rtg_scale=1``, ``obs_loc=0``, ``obs_scale=1``; passing any of them raises).
            :func:`~torchrl_defog.modules.check_env_normalisation` warns when env and model
            both scale.
        device (torch.device, optional): device of the parameters.
        **model_kwargs: :class:`DropSpanDecisionTransformer` keywords (``max_drop_span``,
            ``max_timestep``, ``implicit``, ``obs_loc``, ``obs_scale``, ``rtg_scale``,
            ``attn_implementation``).

    With TorchRL's :class:`~torchrl.modules.DecisionTransformerInferenceWrapper`: that wrapper
    zeroes the observation, action and return-to-go of the slots older than its
    ``inference_context`` (and ``CatFrames(padding="constant")`` zero-pads a young episode) but
    not a stacked drop span. A slot whose observation, action and return-to-go are all exactly
    zero is therefore read as padding: its drop span counts as 0 (training padding has span 0),
    so the two wrappers give the same actions (tested). A real step practically never has all
    three exactly zero (past actions are the ones taken; training padding repeats a real step),
    so training is unchanged; set ``actor.mask_blank_spans = False`` to turn the rule off.

    Examples:
        >>> import torch
        >>> from torchrl_defog.modules import DeFogActor
        >>> cfg = DeFogActor.default_config()
        >>> cfg.n_embd, cfg.n_layer, cfg.n_head, cfg.n_inner = 32, 1, 1, 64
        >>> actor = DeFogActor(4, 2, cfg, max_drop_span=20)
        >>> obs, act, rtg = torch.randn(8, 10, 4), torch.randn(8, 10, 2), torch.randn(8, 10, 1)
        >>> actor(obs, act, rtg, drop_span=torch.zeros(8, 10, 1, dtype=torch.long)).shape
        torch.Size([8, 10, 2])

        The TorchRL pipeline mode (the env normalises):

        >>> actor = DeFogActor(4, 2, cfg, normalize=False)
        >>> float(actor.transformer.rtg_scale), actor.transformer.obs_scale.tolist()
        (1.0, [1.0, 1.0, 1.0, 1.0])

        A blank (masked) slot reads as span 0:

        >>> actor = actor.eval()
        >>> obs[:, :3], act[:, :3], rtg[:, :3] = 0.0, 0.0, 0.0  # masked old context
        >>> span = torch.randint(1, 5, (8, 10, 1))
        >>> span0 = span.clone()
        >>> span0[:, :3] = 0
        >>> torch.equal(actor(obs, act, rtg, drop_span=span), actor(obs, act, rtg,
        ...                                                         drop_span=span0))
        True
    """

    mask_blank_spans = True

    def _build_heads(self, action_dim: int, device) -> None:
        self.action_layer = nn.Linear(self.transformer.hidden_size, action_dim, device=device)
        self.action_layer.apply(_orthogonal_init)

    def forward(
        self,
        observation: torch.Tensor,
        action: torch.Tensor,
        return_to_go: torch.Tensor,
        drop_span: torch.Tensor | None = None,
        timestep: torch.Tensor | None = None,
        mask: torch.Tensor | None = None,
    ) -> torch.Tensor | tuple[torch.Tensor, ...]:
        hidden, aux = self._features(observation, action, return_to_go, drop_span, timestep, mask)
        out = self._heads(hidden)
        return (out, *aux) if aux else out

    def _heads(self, hidden: torch.Tensor) -> torch.Tensor:
        return self.action_layer(hidden).float()


class OnlineDeFogActor(_DeFogActorBase):
    """Gaussian DeFog actor, the drop-span counterpart of :class:`torchrl.modules.OnlineDTActor`.

    Returns ``(loc, scale)`` of the action distribution (``log_std`` squashed by ``tanh`` into
    ``[-5, 2]`` exactly as ``OnlineDTActor``); use it with ``TanhNormal`` in a
    :class:`~torchrl.modules.ProbabilisticActor` and :class:`~torchrl.objectives.OnlineDTLoss`
    (NLL + entropy), the paper's MuJoCo default. Same attributes as ``OnlineDTActor``
    (``transformer``, ``action_layer_mean``, ``action_layer_logstd``). Arguments (``normalize``
    included) and the blank-slot rule as :class:`DeFogActor`; with ``aux_heads=True`` forward returns ``(loc, scale, state_pred,
    return_to_go_pred)``.

    Examples:
        >>> import torch
        >>> from torchrl_defog.modules import OnlineDeFogActor
        >>> cfg = OnlineDeFogActor.default_config()
        >>> cfg.n_embd, cfg.n_layer, cfg.n_head, cfg.n_inner = 32, 1, 1, 64
        >>> actor = OnlineDeFogActor(4, 2, cfg)
        >>> obs, act, rtg = torch.randn(8, 10, 4), torch.randn(8, 10, 2), torch.randn(8, 10, 1)
        >>> loc, scale = actor(obs, act, rtg, drop_span=torch.zeros(8, 10, 1, dtype=torch.long))
        >>> loc.shape, bool((scale > 0).all())
        (torch.Size([8, 10, 2]), True)
    """

    mask_blank_spans = True

    log_std_min: float = -5.0
    log_std_max: float = 2.0

    def _build_heads(self, action_dim: int, device) -> None:
        h = self.transformer.hidden_size
        self.action_layer_mean = nn.Linear(h, action_dim, device=device)
        self.action_layer_logstd = nn.Linear(h, action_dim, device=device)
        self.action_layer_mean.apply(_orthogonal_init)
        self.action_layer_logstd.apply(_orthogonal_init)

    def forward(
        self,
        observation: torch.Tensor,
        action: torch.Tensor,
        return_to_go: torch.Tensor,
        drop_span: torch.Tensor | None = None,
        timestep: torch.Tensor | None = None,
        mask: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, ...]:
        hidden, aux = self._features(observation, action, return_to_go, drop_span, timestep, mask)
        return (*self._heads(hidden), *aux)

    def _heads(self, hidden: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mu = self.action_layer_mean(hidden).float()
        log_std = torch.tanh(self.action_layer_logstd(hidden).float())
        log_std = self.log_std_min + 0.5 * (self.log_std_max - self.log_std_min) * (log_std + 1.0)
        return mu, log_std.exp()


_ARGS = ("observation", "action", "return_to_go", "drop_span", "timestep", "mask")


def make_defog_policy(
    net: DeFogActor | OnlineDeFogActor,
    action_spec: TensorSpec | None = None,
    *,
    observation_key: NestedKey = "observation",
    action_key: NestedKey = "action",
    return_to_go_key: NestedKey = "return_to_go",
    drop_span_key: NestedKey | None = "drop_span",
    timestep_key: NestedKey | None = "timestep",
    mask_key: NestedKey | None = None,
    out_action_key: NestedKey = "action",
    safe: bool = False,
    distribution_kwargs: Mapping | None = None,
    allow_missing_drop_span: bool = False,
) -> ProbabilisticActor:
    """Wraps a DeFog actor into the :class:`~torchrl.modules.ProbabilisticActor` TorchRL's sota
    dt / odt scripts build (``TanhDelta`` on ``"param"`` / ``TanhNormal`` on ``"loc"``, ``"scale"``).

    Keys name the tensordict entries read for each forward argument; ``drop_span_key=None`` gives
    a vanilla DT input, the sampled / deterministic action goes to ``out_action_key``,
    ``timestep_key`` is only read if the model has a timestep embedding, and
    ``mask_key`` (e.g. ``("collector", "mask")``) is off by default: training windows are right
    padded, which the causal mask already hides from valid steps. With aux heads, the predictions
    are written to ``"state_pred"`` and ``"return_to_go_pred"``. For TorchRL's dt script layout
    pass its stacked names (``observation_key="observation_cat"``, ``action_key="action_cat"``,
    ``return_to_go_key="return_to_go_cat"``, ``drop_span_key="drop_span_cat"``).

    A policy with a ``drop_span_key`` refuses an input without that entry (a ``KeyError`` in one
    line naming the key and what usually provides it): a DeFog model fed no spans would act as a
    vanilla DT without a word. ``allow_missing_drop_span=True`` asks for that explicitly (an input
    without spans gets no drop-span embedding); ``drop_span_key=None`` builds a span-free policy.

    Keyword Args:
        safe (bool): ``ProbabilisticActor``'s ``safe``: project the action onto
            ``action_spec``. Defaults to ``False``.
        allow_missing_drop_span (bool): act on inputs without the drop-span entry (no drop-span
            embedding for them) instead of refusing them. Defaults to ``False``.
        distribution_kwargs (dict, optional): entries that update the distribution's keywords,
            as ``ProbabilisticActor``'s ``distribution_kwargs`` (the defaults: ``TanhNormal``
            ``low=-1, high=1, tanh_loc=False, upscale=5``; ``TanhDelta`` the bounds of
            ``action_spec``, else ``-1, 1``). ``None`` (default) keeps the defaults. To
            ``torch.compile`` a policy or a loss around it (as TorchRL's dt / odt scripts do)
            pass ``dict(safe_tanh=False)``: TorchRL's safe tanh raises under compile. For
            ``TanhDelta``, whose keyword is ``safe``, ``safe_tanh`` is accepted as its alias.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_defog.modules import DeFogActor, make_defog_policy
        >>> cfg = DeFogActor.default_config()
        >>> cfg.n_embd, cfg.n_layer, cfg.n_head, cfg.n_inner = 32, 1, 1, 64
        >>> policy = make_defog_policy(DeFogActor(4, 2, cfg))
        >>> td = TensorDict({"observation": torch.randn(8, 10, 4),
        ...     "action": torch.zeros(8, 10, 2),
        ...     "return_to_go": torch.randn(8, 10, 1),
        ...     "drop_span": torch.zeros(8, 10, 1, dtype=torch.long)}, [8, 10])
        >>> policy(td)["action"].shape
        torch.Size([8, 10, 2])

        A policy that ``torch.compile`` accepts (see above):

        >>> compilable = make_defog_policy(DeFogActor(4, 2, cfg),
        ...                                distribution_kwargs=dict(safe_tanh=False))
        >>> compilable.module[1].distribution_kwargs
        {'low': -1.0, 'high': 1.0, 'safe': False}
        >>> out = compilable(td.clone())
        >>> torch.allclose(out["action"], torch.tanh(out["param"]))
        True

    """
    if not isinstance(net, _DeFogActorBase):
        raise TypeError(f"net must be a DeFogActor or OnlineDeFogActor, got {type(net).__name__}.")
    model = net.transformer
    if timestep_key is not None and model.embed_timestep is None:
        timestep_key = None
    keys = (observation_key, action_key, return_to_go_key, drop_span_key, timestep_key, mask_key)
    in_keys = {arg: key for key, arg in zip(keys, _ARGS) if key is not None}
    aux = ["state_pred", "return_to_go_pred"] if net.aux_heads else []
    if isinstance(net, OnlineDeFogActor):
        params = ["loc", "scale"]
        dist_class = TanhNormal
        one = torch.ones((), device=model.obs_loc.device)
        dist_kwargs = {"low": -one, "high": one, "tanh_loc": False, "upscale": 5 * one}
    elif isinstance(net, DeFogActor):
        params = ["param"]
        dist_class = TanhDelta
        if action_spec is not None:
            dist_kwargs = {"low": action_spec.space.low, "high": action_spec.space.high}
        else:
            dist_kwargs = {"low": -1.0, "high": 1.0}
    else:  # a user subclass of the base with other heads
        raise TypeError(f"make_defog_policy knows no distribution for {type(net).__name__}.")
    dist_kwargs.update(_distribution_overrides(dist_class, distribution_kwargs))
    module = TensorDictModule(net, in_keys=in_keys, out_keys=params + aux)
    if drop_span_key is not None and not allow_missing_drop_span:
        module.register_forward_pre_hook(RequireDropSpan(drop_span_key))
    return ProbabilisticActor(
        module,
        in_keys=params,
        out_keys=[out_action_key],
        spec=action_spec,
        safe=safe,
        distribution_class=dist_class,
        distribution_kwargs=dist_kwargs,
        cache_dist=False,
        return_log_prob=False,
    )


class RequireDropSpan:
    """Forward pre-hook of a DeFog policy's module: refuses an input without the drop-span entry.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_defog.modules import DeFogActor, make_defog_policy
        >>> cfg = DeFogActor.default_config()
        >>> cfg.n_embd, cfg.n_layer, cfg.n_head, cfg.n_inner = 16, 1, 1, 32
        >>> policy = make_defog_policy(DeFogActor(4, 2, cfg), drop_span_key="drop_span_cat")
        >>> td = TensorDict({"observation": torch.zeros(1, 3, 4),
        ...     "action": torch.zeros(1, 3, 2),
        ...                  "return_to_go": torch.zeros(1, 3, 1)}, [1, 3])
        >>> try:
        ...     policy(td)
        ... except KeyError as err:
        ...     print(err.args[0][:66])
        DeFog policy: its input has no drop-span entry 'drop_span_cat' (in
    """

    def __init__(self, key: NestedKey):
        self.key = key

    def __call__(self, module, args, kwargs=None):
        td = args[0] if args else (kwargs or {}).get("tensordict")
        if td is None or self.key in td.keys(include_nested=True):
            return None
        keys = sorted(str(k) for k in td.keys(include_nested=True, leaves_only=True))
        raise KeyError(
            f"DeFog policy: its input has no drop-span entry {self.key!r} (input keys: {keys[:12]}"
            f"{' ...' if len(keys) > 12 else ''}); an env provides it with FrameDropTransform (TorchRL's DT "
            "layout stacks it into '*_cat' with UnsqueezeTransform + CatFrames), a replay buffer with "
            "make_defog_buffer (renamed by its RenameTransform); make_defog_policy(..., "
            "allow_missing_drop_span=True) acts without it (no drop-span embedding), drop_span_key=None builds a "
            "span-free policy"
        )


def _distribution_overrides(dist_class: type, distribution_kwargs: Mapping | None) -> dict:
    """The user's distribution keywords for ``dist_class``; ``safe_tanh`` (``TanhNormal``'s
    name) becomes ``TanhDelta``'s ``safe``."""
    extra = dict(distribution_kwargs or {})
    if dist_class is TanhDelta and "safe_tanh" in extra:
        value = extra.pop("safe_tanh")
        if "safe" in extra and bool(extra["safe"]) != bool(value):
            raise ValueError(
                f"distribution_kwargs sets TanhDelta's safe tanh twice, safe={extra['safe']} and "
                f"safe_tanh={value}; pass one."
            )
        extra["safe"] = value
    return extra
