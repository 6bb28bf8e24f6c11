"""TorchRL's TensorDictReplayBufferConfig with sampler=frame_drop / storage=frame_drop over a tiny
dataset serves the windows make_defog_buffer serves; the batch feeds TorchRL's DTLoss built from
network=defog_actor / model=defog_policy / loss=dt."""
import pytest

pytest.importorskip("hydra")

import torch  # noqa: E402
from hydra.utils import instantiate  # noqa: E402
from torchrl.trainers.algorithms.configs.data import ImmutableDatasetWriterConfig, TensorDictReplayBufferConfig  # noqa: E402

from torchrl_defog.hydra.configs import (  # noqa: E402
    DeFogActorConfig, DeFogBufferConfig, DeFogPolicyConfig, DTLossConfig, DTTransformerConfig, FrameDropSamplerConfig,
    FrameDropStorageConfig, MarkovDropConfig, MinariDatasetConfig, OnlineDeFogActorConfig, OnlineDTLossConfig,
    TransitionBufferConfig,
)


def test_torchrl_buffer_with_frame_drop_sampler_feeds_dt_loss(hopper_data):
    data = MinariDatasetConfig(dataset_id_or_path=str(hopper_data[1]))
    rb = instantiate(TensorDictReplayBufferConfig(
        storage=FrameDropStorageConfig(storage=data),
        sampler=FrameDropSamplerConfig(context_len=5, drop_rate=0.5, update_interval=4, seed=0),
        writer=ImmutableDatasetWriterConfig(), batch_size=8))
    ours = instantiate(DeFogBufferConfig(data=data, context_len=5, batch_size=8, drop_rate=0.5, update_interval=4, seed=0))
    for _ in range(5):  # across a mask re-draw
        batch, same = rb.sample(), ours.sample()
        for key in ("index", "drop_span", "observation", "return_to_go", ("collector", "mask")):
            assert torch.equal(batch[key], same[key]), key
    assert batch.shape == (8, 5) and bool((batch["drop_span"] > 0).any())

    loss = instantiate(DTLossConfig(actor_network=DeFogPolicyConfig(net=DeFogActorConfig(
        state_dim=11, action_dim=3, max_drop_span=16,
        transformer_config=DTTransformerConfig(n_embd=16, n_layer=1, n_head=1, n_inner=32)))))
    assert type(loss).__name__ == "DTLoss"
    out = loss(batch)
    out["loss"].backward()
    grads = {n for n, p in loss.named_parameters() if p.grad is not None and bool(p.grad.abs().sum() > 0)}
    assert torch.isfinite(out["loss"]) and any("drop_span" in n for n in grads), sorted(grads)


def test_markov_transitions_and_the_gaussian_head(hopper_data):
    data = MinariDatasetConfig(dataset_id_or_path=str(hopper_data[1]))
    rb = instantiate(TransitionBufferConfig(data=data, batch_size=16, process=MarkovDropConfig(0.2, 0.9), seed=0))
    assert rb.sample().shape == (16,) and type(rb.sampler.process).__name__ == "MarkovDrop"
    windows = instantiate(DeFogBufferConfig(data=data, context_len=4, batch_size=4, drop_rate=0.8, seed=1)).sample()
    loss = instantiate(OnlineDTLossConfig(target_entropy=-3.0, actor_network=DeFogPolicyConfig(net=OnlineDeFogActorConfig(
        state_dim=11, action_dim=3, max_drop_span=16,
        transformer_config=DTTransformerConfig(n_embd=16, n_layer=1, n_head=1, n_inner=32)))))
    assert type(loss).__name__ == "OnlineDTLoss"
    assert torch.isfinite(loss(windows)["loss_log_likelihood"])
