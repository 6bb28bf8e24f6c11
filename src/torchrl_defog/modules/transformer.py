"""The DeFog sequence model: TorchRL's Decision Transformer plus drop-span (and timestep) embeddings."""
from __future__ import annotations

import logging

import torch
from torch import nn
from torchrl.modules import DecisionTransformer

from ._dropout import fast_dropout
from ._gpt2 import gpt2_trunk
from ._inputs import check_inputs
from ._legacy import load_vanilla_dt_state_dict, register_defog_model

__all__ = ["DropSpanDecisionTransformer", "load_vanilla_dt_state_dict", "fast_dropout"]

# Std of the normal init of the new embedding tables (GPT-2's ``initializer_range``).
_EMBED_INIT_STD = 0.02


class _TorchRLVocabWarningFilter(logging.Filter):
    """Drop transformers' warning about GPT-2's bos/eos token ids under TorchRL's ``vocab_size=1``.

    TorchRL builds its GPT-2 trunk with ``vocab_size=1`` (it embeds tokens itself); transformers
    >= 5 then warns once per process that the default bos/eos ids (50256) lie outside the
    vocabulary. They are never used; only that exact message is filtered.
    """

    def filter(self, record: logging.LogRecord) -> bool:
        msg = record.getMessage()
        return not ("_token_id must be `None` or an integer within the vocabulary" in msg
                    and "(between 0 and 0)" in msg)


logging.getLogger("transformers.configuration_utils").addFilter(_TorchRLVocabWarningFilter())


@register_defog_model
class DropSpanDecisionTransformer(DecisionTransformer):
    """Decision Transformer whose state and return-to-go tokens carry a drop-span embedding.

    The DeFog token construction (paper, eq. 1): with :math:`k_t` the drop span (steps since the
    last delivered frame, 0 when delivered) and :math:`\\omega(t)` the optional timestep embedding,

    .. math::
        u_{s_t} = \\phi_s(\\hat s_t) + \\psi(k_t) + \\omega(t),\\quad
        u_{g_t} = \\phi_g(\\hat g_t) + \\psi(k_t) + \\omega(t),\\quad
        u_{a_t} = \\phi_a(a_t) + \\omega(t).

    It extends :class:`torchrl.modules.DecisionTransformer` (HuggingFace GPT-2 trunk) and keeps
    its attributes (``transformer``, ``embed_state``, ``embed_action``, ``embed_return``,
    ``embed_ln``) and config, so a vanilla TorchRL DT state dict loads into it
    (see :func:`load_vanilla_dt_state_dict`). Added parts:

    - ``embed_drop_span``: ``nn.Embedding(max_drop_span + 1, n_embd)``. Spans above
      ``max_drop_span`` are **clamped** to it (they share the last row); negative spans raise.
    - ``embed_timestep`` (only if ``max_timestep`` is given): ``nn.Embedding(max_timestep, n_embd)``
      on all three tokens; timesteps ``>= max_timestep`` are clamped to ``max_timestep - 1``.
    - ``implicit=True``: the paper's ablation: no drop-span table; the state and return-to-go
      tokens get :math:`\\omega(t - k_t)` (the timestep of the delivered frame) instead. Needs
      ``max_timestep``.
    - ``mask`` (bool ``[..., K]``, ``True`` = valid step) becomes GPT-2's ``attention_mask``: no
      token attends to a masked step. Positions stay the slot indices, so, as in training, put
      valid steps first (right padding). Right padding is already invisible to the valid steps
      under the causal mask, so the mask is only needed for other layouts.
    - normalisation in the module (buffers, travel with the checkpoint): the model sees
      ``(observation - obs_loc) / obs_scale`` and ``return_to_go / rtg_scale``; callers pass raw
      values. ``obs_scale`` is clamped to at least ``1e-6``.

    ``drop_span=None`` adds no drop-span embedding: with ``max_timestep=None``, ``obs_loc=0``,
    ``obs_scale=1`` **and** ``rtg_scale=1`` (the default ``rtg_scale`` is 1000, the authors'
    scale) this is exactly TorchRL's vanilla DT forward; :func:`load_vanilla_dt_state_dict`
    sets that normalisation when it loads a vanilla checkpoint (tested against TorchRL's module).

    Args:
        state_dim (int): observation size.
        action_dim (int): action size.
        config (DecisionTransformer.DTConfig or dict, optional): GPT-2 config, as TorchRL's DT.

    Keyword Args:
        max_drop_span (int): largest span with its own embedding row. Defaults to ``1000``
            (the authors size it to the episode length).
        max_timestep (int, optional): size of the timestep table; ``None`` (default, as the
            paper for MuJoCo) disables the timestep embedding.
        implicit (bool): implicit drop-span ablation (see above). Defaults to ``False``.
        obs_loc, obs_scale (Tensor, optional): observation mean / std. Default 0 / 1.
        rtg_scale (float): return-to-go divisor. Defaults to ``1000.0`` (the authors' scale).
        attn_implementation (str, optional): GPT-2 attention backend (``"sdpa"`` or
            ``"eager"``) of HF's forward; ``None`` keeps transformers' default.
        fast_trunk (bool): run the GPT-2 blocks with the module's own functional loop (same
            parameters, ``scaled_dot_product_attention``, bf16 residual stream under bf16
            autocast, a cheaper CPU dropout mask) instead of ``GPT2Model.forward``, which spends
            most of a small model's step in Python (config look-ups, mask building). Same
            outputs (tested against HF's forward). Forward hooks and profilers' module scopes
            on ``transformer`` and its submodules (blocks, attention, MLP) do not fire on this
            path: hooks on this module itself do; pass ``fast_trunk=False`` to hook inside
            the trunk. Defaults to ``True``.
        device (torch.device, optional): device of the parameters.

    Examples:
        >>> import torch
        >>> from torchrl_defog.modules import DropSpanDecisionTransformer
        >>> config = DropSpanDecisionTransformer.DTConfig(n_embd=32, n_layer=1, n_head=1,
        ...                                               n_inner=64)
        >>> model = DropSpanDecisionTransformer(4, 2, config, max_drop_span=50)
        >>> obs, act, rtg = torch.randn(3, 10, 4), torch.randn(3, 10, 2), torch.randn(3, 10, 1)
        >>> span = torch.randint(0, 5, (3, 10, 1))
        >>> model(obs, act, rtg, drop_span=span).shape
        torch.Size([3, 10, 32])
    """

    def __init__(
        self,
        state_dim: int,
        action_dim: int,
        config: dict | DecisionTransformer.DTConfig | None = None,
        *,
        max_drop_span: int = 1000,
        max_timestep: int | None = None,
        implicit: bool = False,
        obs_loc: torch.Tensor | None = None,
        obs_scale: torch.Tensor | None = None,
        rtg_scale: float = 1000.0,
        attn_implementation: str | None = None,
        fast_trunk: bool = True,
        device: torch.device | None = None,
    ):
        super().__init__(state_dim, action_dim, config=config, device=device)
        if int(max_drop_span) < 0:
            raise ValueError(f"max_drop_span must be >= 0, got {max_drop_span}.")
        if max_timestep is not None and int(max_timestep) < 1:
            raise ValueError(f"max_timestep must be >= 1 or None, got {max_timestep}.")
        if implicit and max_timestep is None:
            raise ValueError(
                "implicit=True replaces timestep embeddings of dropped tokens, so it needs "
                "max_timestep (a timestep embedding); got max_timestep=None."
            )
        self.max_drop_span = int(max_drop_span)
        self.max_timestep = None if max_timestep is None else int(max_timestep)
        self.implicit = bool(implicit)
        self.n_positions = self.transformer.config.n_positions
        h = self.hidden_size
        self.embed_drop_span = (
            None if implicit else nn.Embedding(self.max_drop_span + 1, h, device=device)
        )
        self.embed_timestep = (
            None if max_timestep is None else nn.Embedding(self.max_timestep, h, device=device)
        )
        for emb in (self.embed_drop_span, self.embed_timestep):
            if emb is not None:
                nn.init.normal_(emb.weight, std=_EMBED_INIT_STD)
        self.register_buffer("obs_loc", torch.zeros(state_dim, device=device))
        self.register_buffer("obs_scale", torch.ones(state_dim, device=device))
        self.register_buffer("rtg_scale", torch.ones((), device=device))
        self.set_normalization(obs_loc=obs_loc, obs_scale=obs_scale, rtg_scale=rtg_scale)
        if attn_implementation is not None:
            self.transformer.set_attn_implementation(attn_implementation)
        gpt = self.transformer.config
        self.fast_trunk = bool(fast_trunk) and not (
            gpt.scale_attn_by_inverse_layer_idx or gpt.reorder_and_upcast_attn or gpt.add_cross_attention
        )

    @torch.no_grad()
    def set_normalization(
        self,
        obs_loc: torch.Tensor | None = None,
        obs_scale: torch.Tensor | None = None,
        rtg_scale: float | torch.Tensor | None = None,
    ) -> None:
        """Sets (in place) the observation mean / std and the return-to-go scale; ``None`` keeps."""
        for name, value in (("obs_loc", obs_loc), ("obs_scale", obs_scale)):
            if value is None:
                continue
            value = torch.as_tensor(value, dtype=torch.float32)
            if value.shape not in ((), (self.state_dim,)):
                raise ValueError(
                    f"{name} must have shape [{self.state_dim}] (state_dim) or be a scalar, "
                    f"got {tuple(value.shape)}."
                )
            if name == "obs_scale":
                value = value.clamp_min(1e-6)
            getattr(self, name).copy_(value.expand(self.state_dim))
        if rtg_scale is not None:
            rtg_scale = torch.as_tensor(rtg_scale, dtype=torch.float32)
            if rtg_scale.numel() != 1 or not bool(rtg_scale > 0):
                raise ValueError(f"rtg_scale must be a positive scalar, got {rtg_scale}.")
            self.rtg_scale.copy_(rtg_scale.reshape(()))

    def normalize_observation(self, observation: torch.Tensor) -> torch.Tensor:
        """The observation as the model sees it."""
        return (observation - self.obs_loc) / self.obs_scale

    def normalize_return_to_go(self, return_to_go: torch.Tensor) -> torch.Tensor:
        """The return-to-go as the model sees it."""
        return return_to_go / self.rtg_scale

    def _check_inputs(self, observation, action, return_to_go, drop_span, timestep, mask):
        check_inputs(self, observation, action, return_to_go, drop_span, timestep, mask)

    def tokens(
        self,
        observation: torch.Tensor,
        action: torch.Tensor,
        return_to_go: torch.Tensor,
        drop_span: torch.Tensor | None = None,
        timestep: torch.Tensor | None = None,
        mask: torch.Tensor | None = None,
        position: torch.Tensor | None = None,
        state_only: bool = False,
    ) -> torch.Tensor:
        """Trunk outputs for all tokens, ``[*batch, K, 3, n_embd]`` in order (rtg, state, action).

        With ``position`` (int64 ``[*batch]``): only the state-token feature of that slot of each
        context, ``[*batch, n_embd]`` (``tokens(...)[..., position, 1, :]``), the last block then
        computed for that one token (in eval mode on the fast trunk): what one action per env
        step needs (:class:`~torchrl_defog.modules.DeFogInferenceWrapper`).

        With ``state_only=True``: the state-token features of every slot, ``[*batch, K, n_embd]``
        (``tokens(...)[..., 1, :]``, what the action head reads), the last block computed for the
        state tokens alone on the fast trunk (a third of its queries, MLP and output projection;
        keys and values of all tokens). The same forward values; in training the dropout masks
        are the whole block's, read at the state rows, so the random stream is unchanged; the
        gradients are the same up to summation order."""
        self._check_inputs(observation, action, return_to_go, drop_span, timestep, mask)
        batch_shape, K = observation.shape[:-2], observation.shape[-2]
        s = self.embed_state(self.normalize_observation(observation))
        a = self.embed_action(action)
        g = self.embed_return(self.normalize_return_to_go(return_to_go))
        span = None if drop_span is None else drop_span.squeeze(-1)
        if span is not None and self.embed_drop_span is not None:
            d = self.embed_drop_span(span.clamp(max=self.max_drop_span))
            s = s + d
            g = g + d
        if self.embed_timestep is not None:
            t = timestep.squeeze(-1).clamp(max=self.max_timestep - 1)
            w = self.embed_timestep(t)
            w_sg = self.embed_timestep((t - span).clamp(min=0)) if self.implicit else w
            s = s + w_sg
            g = g + w_sg
            a = a + w
        # (R_1, s_1, a_1, R_2, ...): states predict actions autoregressively
        x = torch.stack((g, s, a), dim=-2).reshape(-1, 3 * K, self.hidden_size)
        x = self.embed_ln(x)
        token_mask = None if mask is None else mask.reshape(-1, K).repeat_interleave(3, dim=-1)
        if state_only and position is None:
            if self.fast_trunk:
                return self._trunk(x, token_mask, rows=slice(1, None, 3)).reshape(*batch_shape, K, self.hidden_size)
            return self._full_trunk(x, token_mask).reshape(*batch_shape, K, 3, self.hidden_size)[..., 1, :]
        if position is not None:  # only the state token of slot ``position`` (per sequence)
            query = 3 * position.reshape(-1) + 1
            if self.fast_trunk and not self.training:
                return self._trunk(x, token_mask, query).reshape(*batch_shape, self.hidden_size)
            rows = torch.arange(x.shape[0], device=x.device)
            return self._full_trunk(x, token_mask)[rows, query].reshape(*batch_shape, self.hidden_size)
        return self._full_trunk(x, token_mask).reshape(*batch_shape, K, 3, self.hidden_size)

    def _full_trunk(self, x: torch.Tensor, token_mask: torch.Tensor | None) -> torch.Tensor:
        if self.fast_trunk:
            return self._trunk(x, token_mask)
        attention_mask = None if token_mask is None else token_mask.long()
        return self.transformer(inputs_embeds=x, attention_mask=attention_mask)["last_hidden_state"]

    def _trunk(self, x: torch.Tensor, token_mask: torch.Tensor | None, query: torch.Tensor | None = None,
               rows: slice | None = None) -> torch.Tensor:
        """GPT-2's forward (pre-LN blocks, learned positions) on ``self.transformer``'s parameters.

        Functional: the same parameters and the same math as ``GPT2Model.forward`` (tested), in
        far fewer Python calls, with two speed-ups:

        - under ``torch.autocast(dtype=bfloat16)`` the whole residual stream runs in bf16 with
          the (fp32 master) parameters cast once per forward, instead of autocast's fp32 round
          trip around every layer norm (most of a bf16 step's time went to those casts);
        - on CPU, dropout masks come from :func:`fast_dropout` (16 random bits per element from
          one 64-bit draw per 4 elements, ~3x faster than ``F.dropout``'s per-element draws).

        Module hooks registered on ``self.transformer`` or its submodules do not fire here (they
        are not called); build with ``fast_trunk=False`` for HF's forward where they do.

        ``query`` (int64 ``[B]``, eval only): return ``[B, h]``, the output of token
        ``query[b]`` of each sequence only; the last block then computes that token's query,
        attention and MLP alone (keys and values of all tokens are still needed).
        """
        return gpt2_trunk(self.transformer, x, token_mask, query, rows)

    def forward(
        self,
        observation: torch.Tensor,
        action: torch.Tensor,
        return_to_go: torch.Tensor,
        drop_span: torch.Tensor | None = None,
        timestep: torch.Tensor | None = None,
        mask: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """State-token features ``[*batch, K, n_embd]`` (as TorchRL's DT returns)."""
        return self.tokens(observation, action, return_to_go, drop_span, timestep, mask, state_only=True)
