"""GPT-2's forward (pre-LN blocks, learned positions) as plain functions of a ``GPT2Model``.

The fast trunk of :class:`~torchrl_defog.modules.DropSpanDecisionTransformer`
(``fast_trunk=True``): the same parameters and the same math as ``GPT2Model.forward`` (tested),
in far fewer Python calls. :func:`gpt2_block` is one block, used for every block of
:func:`gpt2_trunk` and, on the eval fast path, for the last block computed for one token per
sequence only.
"""
from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from ._dropout import fast_dropout, module_dropout

__all__ = ["gpt2_block", "gpt2_trunk"]


def _attention(q, k, v, allowed, dropout: nn.Dropout, scale: float, rows=None) -> torch.Tensor:
    p = dropout.p if dropout.training else 0.0
    if p == 0.0 or q.device.type != "cpu":
        return F.scaled_dot_product_attention(
            q, k, v, attn_mask=allowed, is_causal=allowed is None, dropout_p=p, scale=scale
        )
    # CPU training with attention dropout: SDPA falls back to its math path and ATen's slow
    # per-element dropout; the same math with the fast mask
    T = q.shape[-2]
    if allowed is None:
        hidden = torch.ones(T, T, dtype=torch.bool, device=q.device).triu(1)
    else:
        hidden = ~allowed
    scores = (q @ k.transpose(-1, -2)) * scale
    scores = scores.masked_fill_(hidden, float("-inf"))  # in place: the product is ours
    weights = torch.softmax(scores, dim=-1, dtype=torch.float32).to(q.dtype)
    return fast_dropout(weights, p, rows=rows) @ v


def _cast(t: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    return t if t.dtype == dtype else t.to(dtype)


def _linear(inp: torch.Tensor, conv: nn.Module, dtype: torch.dtype, relu: bool = False) -> torch.Tensor:
    """HF's ``Conv1D`` (weight ``[in, out]``) with its parameters cast to ``dtype``; ``relu``
    applies ReLU in place on the product (no second ``[tokens, n_inner]`` buffer)."""
    out = torch.addmm(_cast(conv.bias, dtype), inp.reshape(-1, inp.shape[-1]), _cast(conv.weight, dtype))
    if relu:
        out = torch.relu_(out)
    return out.view(*inp.shape[:-1], out.shape[-1])


def _norm(inp: torch.Tensor, ln: nn.LayerNorm, dtype: torch.dtype) -> torch.Tensor:
    return F.layer_norm(inp, ln.normalized_shape, _cast(ln.weight, dtype), _cast(ln.bias, dtype), ln.eps)


def gpt2_block(
    x_q: torch.Tensor, x: torch.Tensor, blk: nn.Module, allowed: torch.Tensor | None, dtype: torch.dtype,
    rows=None,
) -> torch.Tensor:
    """One GPT-2 block for the tokens ``x_q`` (all of ``x``, or a subset) attending to every
    token of ``x``. ``rows=(T, index)``: ``x_q`` is ``x[:, index]`` in training, and its
    dropout masks are those the whole block would draw, read at ``index``."""
    B, T, h = x.shape
    attn, hx = blk.attn, _norm(x, blk.ln_1, dtype)
    if x_q is x:
        q, k, v = _linear(hx, attn.c_attn, dtype).split(h, dim=-1)
    else:  # keys and values of all tokens, the query of the selected ones only
        w, bias = _cast(attn.c_attn.weight, dtype), _cast(attn.c_attn.bias, dtype)
        k, v = torch.addmm(bias[h:], hx.reshape(-1, h), w[:, h:]).view(B, T, 2 * h).split(h, dim=-1)
        hx_q = _norm(x_q, blk.ln_1, dtype) if rows is None else hx[:, rows[1]]  # layer norm is per token
        q = torch.addmm(bias[:h], hx_q.reshape(-1, h), w[:, :h]).view(x_q.shape)
    q, k, v = (t.view(B, t.shape[1], -1, attn.head_dim).transpose(1, 2) for t in (q, k, v))
    y = _attention(q, k, v, allowed, attn.attn_dropout, attn.scaling, rows)
    y = y.transpose(1, 2).reshape(x_q.shape)
    x_q = x_q + module_dropout(_linear(y, attn.c_proj, dtype), attn.resid_dropout, rows)
    mlp = blk.mlp
    hm = _norm(x_q, blk.ln_2, dtype)
    if type(mlp.act) is nn.ReLU:  # TorchRL's DT config: in place on the product
        m = _linear(hm, mlp.c_fc, dtype, relu=True)
    else:
        m = mlp.act(_linear(hm, mlp.c_fc, dtype))
    return x_q + module_dropout(_linear(m, mlp.c_proj, dtype), mlp.dropout, rows)


def gpt2_trunk(
    gpt: nn.Module, x: torch.Tensor, token_mask: torch.Tensor | None, query: torch.Tensor | None = None,
    rows: slice | None = None,
) -> torch.Tensor:
    """``gpt`` (a ``GPT2Model``)'s forward on the embeddings ``x`` (``[B, T, h]``), functional.

    See :meth:`DropSpanDecisionTransformer._trunk
    <torchrl_defog.modules.DropSpanDecisionTransformer._trunk>` (the bf16 residual stream,
    the CPU dropout masks, ``token_mask``, ``query`` and ``rows``).
    """
    B, T = x.shape[:2]
    device_type = x.device.type
    dtype = torch.get_autocast_dtype(device_type) if torch.is_autocast_enabled(device_type) else x.dtype
    with torch.autocast(device_type, enabled=False):
        x = x.to(dtype)
        x = module_dropout(x + _cast(gpt.wpe.weight[:T], dtype), gpt.drop)
        allowed = None
        if token_mask is not None:
            # causal & valid key; a token always sees itself, so masked (e.g. left-padded)
            # queries stay finite and cannot turn the values of later layers into NaN
            eye = torch.eye(T, dtype=torch.bool, device=x.device)
            causal = torch.ones(T, T, dtype=torch.bool, device=x.device).tril()
            allowed = (causal & (token_mask.bool().unsqueeze(-2) | eye)).unsqueeze(1)
        blocks = list(gpt.h)
        for blk in blocks if query is None and rows is None else blocks[:-1]:
            x = gpt2_block(x, x, blk, allowed, dtype)
        if rows is not None:  # the last block for the tokens ``rows`` of every sequence only
            position = torch.arange(T, device=x.device)[rows]
            if allowed is None:
                q_allowed = (torch.arange(T, device=x.device) <= position.unsqueeze(1)).view(1, 1, -1, T)
            else:
                q_allowed = allowed[:, :, rows]
            return _norm(gpt2_block(x[:, rows], x, blocks[-1], q_allowed, dtype, (T, rows)), gpt.ln_f, dtype)
        if query is None:
            return _norm(x, gpt.ln_f, dtype)
        # the last block for one token per sequence: its row of the attention mask
        rows = torch.arange(B, device=x.device)
        if allowed is None:
            q_allowed = torch.arange(T, device=x.device).unsqueeze(0) <= query.unsqueeze(1)
        else:
            q_allowed = allowed[rows, 0, query]
        x_q = gpt2_block(x[rows, query].unsqueeze(1), x, blocks[-1], q_allowed.view(B, 1, 1, T), dtype)
        return _norm(x_q.squeeze(1), gpt.ln_f, dtype)
