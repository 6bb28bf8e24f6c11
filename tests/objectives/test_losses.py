import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

from torchrl_defog.modules import DeFogActor, freeze_trunk, make_defog_policy
from torchrl_defog.objectives import DiscreteDTLoss, ReconstructionLoss

from ..modules._tiny import ACT, K, OBS, batch_td, tiny_config


def _aux_batch(valid):
    td = batch_td(4, valid=valid)
    td["next", "observation"] = torch.randn(4, K, OBS)
    td["next", "return_to_go"] = torch.randn(4, K, 1) * 100
    return td


def test_reconstruction_loss_matches_manual_and_masks_padding():
    net = DeFogActor(OBS, ACT, tiny_config(), aux_heads=True, obs_loc=torch.ones(OBS), rtg_scale=100.0).eval()
    policy = make_defog_policy(net)
    loss_fn = ReconstructionLoss(policy, state_coef=0.5, return_coef=2.0)
    td = _aux_batch(torch.tensor([K, 2, 4, 1]))
    out = loss_fn(td)
    _, s_pred, g_pred = net(td["observation"], td["action"], td["return_to_go"], td["drop_span"])
    mask = td["collector", "mask"]
    s_manual = ((s_pred - (td["next", "observation"] - 1)) ** 2)[mask].mean()
    g_manual = ((g_pred - td["next", "return_to_go"] / 100) ** 2)[mask].mean()
    torch.testing.assert_close(out["loss_state"], 0.5 * s_manual)
    torch.testing.assert_close(out["loss_return_to_go"], 2.0 * g_manual)
    # padded targets do not matter
    td2 = td.clone()
    td2["next", "observation"] = torch.where(mask.unsqueeze(-1), td["next", "observation"], 1e3)
    torch.testing.assert_close(loss_fn(td2)["loss_state"], out["loss_state"])
    # gradients reach the aux heads (and with freeze_trunk only them)
    freeze_trunk(net, train="aux_heads")
    (out["loss_state"] + out["loss_return_to_go"]).backward()
    assert {n for n, p in net.named_parameters() if p.grad is not None} == {
        "aux_state_head.weight", "aux_state_head.bias", "aux_return_head.weight", "aux_return_head.bias"}


def test_reconstruction_loss_keys_and_errors():
    policy = make_defog_policy(DeFogActor(OBS, ACT, tiny_config(), aux_heads=True))
    loss_fn = ReconstructionLoss(policy)
    loss_fn.set_keys(state_target="true_next_obs")
    assert "true_next_obs" in loss_fn.in_keys
    with pytest.raises(ValueError, match="not an accepted tensordict key"):
        loss_fn.set_keys(foo="bar")
    with pytest.raises(ValueError, match="aux_heads=True"):
        ReconstructionLoss(make_defog_policy(DeFogActor(OBS, ACT, tiny_config())))


@pytest.mark.parametrize("target_form", ["index", "index1", "onehot"])
def test_discrete_loss_equals_cross_entropy_over_valid_steps(target_form):
    n_actions = 5
    actor = TensorDictModule(torch.nn.Linear(OBS, n_actions), in_keys=["observation"], out_keys=["logits"])
    loss_fn = DiscreteDTLoss(actor)
    td = batch_td(4, valid=torch.tensor([K, 3, 1, 6]))
    index = torch.randint(0, n_actions, (4, K))
    td["action"] = {"index": index, "index1": index.unsqueeze(-1),
                    "onehot": torch.nn.functional.one_hot(index, n_actions).float()}[target_form]
    loss = loss_fn(td)["loss"]
    logits = actor(td.clone())["logits"]
    mask = td["collector", "mask"]
    manual = torch.nn.functional.cross_entropy(logits[mask], index[mask])
    torch.testing.assert_close(loss, manual)
    loss.backward()
    assert actor.module.weight.grad is not None


def test_discrete_loss_bad_target():
    actor = TensorDictModule(torch.nn.Linear(OBS, 5), in_keys=["observation"], out_keys=["logits"])
    loss_fn = DiscreteDTLoss(actor)
    td = TensorDict({"observation": torch.randn(2, K, OBS), "action": torch.randn(2, K, 2)}, [2, K])
    with pytest.raises(TypeError, match="one-hot of shape"):
        loss_fn(td)
    td["action"] = torch.zeros(2, K, 3, dtype=torch.long)
    with pytest.raises(ValueError, match="must be an index of shape"):
        loss_fn(td)
