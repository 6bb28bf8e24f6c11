"""Tiny models and batches shared by the modules / objectives tests."""
import torch
from tensordict import TensorDict
from torchrl.modules import DecisionTransformer

OBS, ACT, K = 3, 2, 6


def tiny_config(dropout=0.0, n_positions=64):
    return DecisionTransformer.DTConfig(
        n_embd=16, n_layer=1, n_head=2, n_inner=32, n_positions=n_positions,
        resid_pdrop=dropout, attn_pdrop=dropout,
    )


def inputs(*batch, k=K, seed=0, max_span=4):
    g = torch.Generator().manual_seed(seed)
    return dict(
        observation=torch.randn(*batch, k, OBS, generator=g),
        action=torch.rand(*batch, k, ACT, generator=g) * 2 - 1,
        return_to_go=torch.randn(*batch, k, 1, generator=g),
        drop_span=torch.randint(0, max_span + 1, (*batch, k, 1), generator=g),
        timestep=torch.randint(0, 50, (*batch, k, 1), generator=g),
    )


def batch_td(b=4, k=K, valid=None, seed=0):
    """A training batch as the sampler writes it: [B, K] with ("collector", "mask")."""
    x = inputs(b, k=k, seed=seed)
    if valid is None:
        valid = torch.full((b,), k)
    mask = torch.arange(k) < valid.unsqueeze(-1)
    td = TensorDict(x, [b, k])
    for key in ("observation", "action", "return_to_go", "drop_span", "timestep"):
        td[key] = torch.where(mask.view(b, k, 1), td[key], torch.zeros_like(td[key]))
    td["collector", "mask"] = mask
    return td
