import pytest
import torch
from torchrl.objectives import DTLoss, OnlineDTLoss

from torchrl_defog.modules import DeFogActor, OnlineDeFogActor, freeze_trunk, make_defog_policy

from ._tiny import ACT, OBS, batch_td, tiny_config

VARIANTS = {
    ("drop_span",): {"transformer.embed_drop_span.weight"},
    ("action_head",): {"action_layer.weight", "action_layer.bias"},
    ("drop_span", "action_head"): {"transformer.embed_drop_span.weight", "action_layer.weight", "action_layer.bias"},
}


@pytest.mark.parametrize("train", list(VARIANTS))
def test_gradients_reach_only_trainable_through_dtloss(train):
    net = DeFogActor(OBS, ACT, tiny_config(dropout=0.1), max_timestep=50)
    policy = make_defog_policy(net)
    loss_fn = DTLoss(policy)  # functional params built before freezing: freezing must still apply
    params = freeze_trunk(policy, train=train)
    names = {n for n, p in net.named_parameters() if any(p is q for q in params)}
    assert names == VARIANTS[train]
    before = {n: p.detach().clone() for n, p in net.named_parameters()}
    opt = torch.optim.AdamW(params, lr=1e-2, weight_decay=1e-3)
    loss_fn(batch_td(4, valid=torch.tensor([6, 2, 4, 6])))["loss"].backward()
    for n, p in net.named_parameters():
        if n in VARIANTS[train]:
            assert p.grad is not None and p.grad.abs().sum() > 0, n
        else:
            assert p.grad is None, n
    opt.step()
    for n, p in net.named_parameters():
        assert torch.equal(p, before[n]) != (n in VARIANTS[train]), n


def test_online_actor_heads_and_dropout_choice():
    net = OnlineDeFogActor(OBS, ACT, tiny_config(dropout=0.1))
    policy = make_defog_policy(net)
    loss_fn = OnlineDTLoss(policy, target_entropy=-2.0)
    params = freeze_trunk(net, train="action_head")
    assert len(params) == 4
    td = batch_td(4)
    td["action"] = td["action"].clamp(-0.9, 0.9)
    out = loss_fn(td)
    (out["loss_log_likelihood"] + out["loss_entropy"]).backward()
    grads = {n for n, p in net.named_parameters() if p.grad is not None}
    assert grads == {f"action_layer_{h}.{w}" for h in ("mean", "logstd") for w in ("weight", "bias")}
    dropouts = [m for m in net.transformer.modules() if isinstance(m, torch.nn.Dropout)]
    assert dropouts and all(m.p == 0.1 for m in dropouts)  # default: frozen dropout kept
    freeze_trunk(net, train="action_head", frozen_dropout=False)
    net.train()
    assert all(m.p == 0.0 for m in dropouts)


def test_refreeze_and_errors():
    net = DeFogActor(OBS, ACT, tiny_config(), aux_heads=True, max_timestep=10)
    freeze_trunk(net, train=("drop_span", "action_head"))
    freeze_trunk(net, train=("timestep", "aux_heads"))
    trainable = {n for n, p in net.named_parameters() if p.requires_grad}
    assert trainable == {"transformer.embed_timestep.weight", "aux_state_head.weight", "aux_state_head.bias",
                         "aux_return_head.weight", "aux_return_head.bias"}
    assert freeze_trunk(net, train=()) == []
    with pytest.raises(ValueError, match="unknown group 'blocks'"):
        freeze_trunk(net, train=("blocks",))
    implicit = DeFogActor(OBS, ACT, tiny_config(), max_timestep=10, implicit=True)
    with pytest.raises(ValueError, match="no drop-span table"):
        freeze_trunk(implicit)
    with pytest.raises(TypeError, match="needs a DeFogActor"):
        freeze_trunk(torch.nn.Linear(2, 2))
