"""Discrete-action DeFog on pixels: Nature-DQN CNN state encoder and a categorical head."""
from __future__ import annotations

import torch
from tensordict.nn import InteractionType, TensorDictModule
from tensordict.utils import NestedKey
from torch import nn
from torchrl.modules import OneHotCategorical, ProbabilisticActor

from .actors import _ARGS, _DeFogActorBase, _orthogonal_init
from .transformer import DropSpanDecisionTransformer

__all__ = ["NatureCNNEncoder", "PixelDropSpanDecisionTransformer", "DiscreteDeFogActor", "make_discrete_defog_policy"]


class NatureCNNEncoder(nn.Module):
    """The Nature-DQN torso: conv 32-64-64 (kernels 8/4/3, strides 4/2/1), ReLU, linear to ``out_dim``.

    Reads ``uint8`` (or float in ``[0, 255]``) frames ``[*batch, C, 84, 84]`` and divides by 255.
    The output passes through ``tanh``, as the Decision Transformer's Atari state encoder.

    Examples:
        >>> import torch
        >>> enc = NatureCNNEncoder(4, 128)
        >>> enc(torch.zeros(2, 5, 4, 84, 84, dtype=torch.uint8)).shape
        torch.Size([2, 5, 128])
    """

    def __init__(self, in_channels: int = 4, out_dim: int = 128, frame_size: int = 84):
        super().__init__()
        self.in_channels, self.frame_size = int(in_channels), int(frame_size)
        self.convs = nn.Sequential(
            nn.Conv2d(in_channels, 32, 8, stride=4), nn.ReLU(),
            nn.Conv2d(32, 64, 4, stride=2), nn.ReLU(),
            nn.Conv2d(64, 64, 3, stride=1), nn.ReLU(),
            nn.Flatten(),
        )
        with torch.no_grad():
            n = self.convs(torch.zeros(1, in_channels, frame_size, frame_size)).shape[-1]
        self.linear = nn.Linear(n, out_dim)

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        lead = frames.shape[:-3]
        x = frames.reshape(-1, *frames.shape[-3:]).float().div_(255.0)
        return torch.tanh(self.linear(self.convs(x))).reshape(*lead, -1)


class PixelDropSpanDecisionTransformer(DropSpanDecisionTransformer):
    """:class:`DropSpanDecisionTransformer` whose state token embeds a frame stack with a CNN.

    ``frame_encoder`` is a :class:`NatureCNNEncoder` (frames ``[*batch, K, C, H, W]``, ``uint8``)
    whose output is the state embedding (``embed_state`` is the identity);
    the action token embeds a one-hot action with ``embed_action`` (a linear map of a one-hot
    vector: a lookup table, and an all-zero "no action yet" slot maps to the bias). Everything
    else (drop-span and timestep embeddings, trunk, masks) is the parent's.

    Args:
        frame_shape (tuple): ``(C, H, W)`` of an observation. Defaults to ``(4, 84, 84)``.
        n_actions (int): number of discrete actions.
        config: GPT-2 config as the parent. Keyword args as the parent (no ``obs_loc`` /
            ``obs_scale``: frames are divided by 255 in the encoder).
    """

    def __init__(self, frame_shape=(4, 84, 84), n_actions: int = 4, config=None, **kwargs):
        for k in ("obs_loc", "obs_scale"):
            kwargs.pop(k, None)
        hidden = (config or {}).get("n_embd") if isinstance(config, dict) else getattr(config, "n_embd", None)
        # state_dim is the encoder's output size: the parent's checks then see features [.., K, h]
        super().__init__(hidden or 128, n_actions, config, **kwargs)
        self.frame_shape = tuple(int(s) for s in frame_shape)
        if len(self.frame_shape) != 3 or self.frame_shape[1] != self.frame_shape[2]:
            raise ValueError(f"frame_shape must be (C, H, H), got {frame_shape!r}")
        device = self.obs_loc.device
        self.frame_encoder = NatureCNNEncoder(self.frame_shape[0], self.hidden_size, self.frame_shape[1]).to(device)
        # the parent embeds the encoder's features as the state token; no extra linear map
        self.embed_state = nn.Identity()

    def tokens(self, observation, action, return_to_go, drop_span=None, timestep=None, mask=None, position=None,
               state_only=False):
        """Trunk outputs ``[*batch, K, 3, n_embd]``; ``observation`` is ``[*batch, K, C, H, W]``
        (``position``, ``state_only``: as the parent's ``tokens``)."""
        if observation.ndim < 4 or tuple(observation.shape[-3:]) != self.frame_shape:
            raise ValueError(
                f"observation must be [*batch, K, {', '.join(map(str, self.frame_shape))}] frames, "
                f"got shape {tuple(observation.shape)}."
            )
        features = self.frame_encoder(observation)
        return super().tokens(features, action, return_to_go, drop_span, timestep, mask, position=position,
                              state_only=state_only)


class DiscreteDeFogActor(_DeFogActorBase):
    """Discrete-action DeFog actor on pixels: action logits from the state token, no ``tanh``.

    The authors' Atari code puts ``tanh`` on the logits, which caps the softmax; here the
    linear head's output is the logits. Train with
    :class:`~torchrl_defog.objectives.DiscreteDTLoss` (cross-entropy).

    Args:
        frame_shape (tuple): ``(C, H, W)`` (default ``(4, 84, 84)``).
        n_actions (int): number of actions.
        transformer_config (dict or DTConfig, optional): GPT-2 config; missing entries take
            :meth:`default_config` (the paper's Atari trunk: hidden 128, 6 layers, 8 heads).
        **model_kwargs: :class:`DropSpanDecisionTransformer` keywords (``max_drop_span``,
            ``max_timestep``, ``rtg_scale``...).

    Examples:
        >>> import torch
        >>> from torchrl_defog.modules.atari import DiscreteDeFogActor
        >>> cfg = dict(n_embd=32, n_layer=1, n_head=1, n_inner=64, n_positions=64)
        >>> actor = DiscreteDeFogActor((4, 84, 84), 6, cfg, max_drop_span=8)
        >>> obs = torch.zeros(2, 5, 4, 84, 84, dtype=torch.uint8)
        >>> actor(obs, torch.zeros(2, 5, 6), torch.ones(2, 5, 1),
        ...       drop_span=torch.zeros(2, 5, 1, dtype=torch.long)).shape
        torch.Size([2, 5, 6])
    """

    def __init__(self, frame_shape=(4, 84, 84), n_actions: int = 4, transformer_config=None, *,
                 device=None, **model_kwargs):
        nn.Module.__init__(self)
        if transformer_config is not None and not isinstance(transformer_config, dict):
            import dataclasses

            transformer_config = dataclasses.asdict(transformer_config)
        # missing entries take the paper's Atari values
        transformer_config = {**self.default_config(), **(transformer_config or {})}
        self.transformer = PixelDropSpanDecisionTransformer(
            frame_shape, n_actions, transformer_config, device=device, **model_kwargs
        )
        self.aux_heads = False
        self.n_actions = int(n_actions)
        self._build_heads(n_actions, device)

    @classmethod
    def default_config(cls) -> dict:
        """The paper's Atari trunk: hidden 128, 6 layers, 8 heads."""
        return dict(n_embd=128, n_layer=6, n_head=8, n_inner=512, activation="relu",
                    n_positions=1024, resid_pdrop=0.1, attn_pdrop=0.1)

    def _build_heads(self, action_dim: int, device) -> None:
        self.action_layer = nn.Linear(self.transformer.hidden_size, action_dim, device=device)
        self.action_layer.apply(_orthogonal_init)

    def forward(self, observation, action, return_to_go, drop_span=None, timestep=None, mask=None):
        hidden, _ = self._features(observation, action, return_to_go, drop_span, timestep, mask)
        return self._heads(hidden)

    def _heads(self, hidden):
        return self.action_layer(hidden).float()


def make_discrete_defog_policy(
    net: DiscreteDeFogActor,
    action_spec=None,
    *,
    sample: bool = False,
    observation_key: NestedKey = "observation",
    action_key: NestedKey = "action",
    return_to_go_key: NestedKey = "return_to_go",
    drop_span_key: NestedKey | None = "drop_span",
    timestep_key: NestedKey | None = "timestep",
    logits_key: NestedKey = "logits",
) -> ProbabilisticActor:
    """A ``ProbabilisticActor`` with a one-hot categorical over ``net``'s logits.

    ``sample=False`` takes the argmax action (``InteractionType.MODE``), ``sample=True`` samples
    from the softmax (``InteractionType.RANDOM``); an explicit
    ``tensordict.nn.set_interaction_type`` context overrides it. The action is one-hot, as
    TorchRL's ALE envs expect. ``drop_span_key=None`` gives a vanilla DT input.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_defog.modules.atari import (DiscreteDeFogActor,
        ...                                          make_discrete_defog_policy)
        >>> cfg = dict(n_embd=32, n_layer=1, n_head=1, n_inner=64, n_positions=64)
        >>> policy = make_discrete_defog_policy(DiscreteDeFogActor((4, 84, 84), 6, cfg))
        >>> td = TensorDict({"observation": torch.zeros(2, 5, 4, 84, 84, dtype=torch.uint8),
        ...     "action": torch.zeros(2, 5, 6), "return_to_go": torch.ones(2, 5, 1),
        ...     "drop_span": torch.zeros(2, 5, 1, dtype=torch.long)}, [2, 5])
        >>> out = policy(td)
        >>> out["logits"].shape, out["action"].sum(-1).unique().tolist()
        (torch.Size([2, 5, 6]), [1])
    """
    if not isinstance(net, DiscreteDeFogActor):
        raise TypeError(f"net must be a DiscreteDeFogActor, got {type(net).__name__}.")
    if timestep_key is not None and net.transformer.embed_timestep is None:
        timestep_key = None
    keys = (observation_key, action_key, return_to_go_key, drop_span_key, timestep_key, None)
    in_keys = {arg: key for key, arg in zip(keys, _ARGS) if key is not None}
    module = TensorDictModule(net, in_keys=in_keys, out_keys=[logits_key])
    return ProbabilisticActor(
        module,
        in_keys={"logits": logits_key},
        out_keys=[action_key],
        spec=action_spec,
        distribution_class=OneHotCategorical,
        default_interaction_type=InteractionType.RANDOM if sample else InteractionType.MODE,
        cache_dist=False,
        return_log_prob=False,
    )
