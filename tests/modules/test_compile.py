"""``torch.compile`` of a dt.py-style update (policy + TorchRL ``DTLoss``) equals eager.

One compile (inductor, tiny model, two steps): about 20-60 s on a CPU, hence ``slow``.
"""
import copy

import pytest
import torch
from torchrl.objectives import DTLoss

from torchrl_defog.modules import DeFogActor, make_defog_policy

from ._tiny import ACT, K, OBS, batch_td, tiny_config

CAT_KEYS = dict(observation_key="observation_cat", action_key="action_cat", return_to_go_key="return_to_go_cat",
                drop_span_key="drop_span_cat")


def _cat_batch(seed):
    td = batch_td(4, valid=torch.tensor([K, 3, 1, 5]), seed=seed)
    for key in ("observation", "action", "return_to_go", "drop_span"):
        td[f"{key}_cat"] = td.pop(key)
    return td


def _loss_module():
    torch.manual_seed(0)
    net = DeFogActor(OBS, ACT, tiny_config(dropout=0.0), max_drop_span=4, normalize=False)
    net.transformer.transformer.drop.p = 0.0  # GPT-2's embedding dropout: train mode, deterministic
    policy = make_defog_policy(net, **CAT_KEYS, distribution_kwargs=dict(safe_tanh=False))
    loss = DTLoss(policy)
    loss.set_keys(action_target="action_cat")  # as TorchRL's dt script
    return loss


def _update(loss_module):
    def update(data):
        for p in loss_module.parameters():
            p.grad = None
        loss = loss_module(data)["loss"]
        loss.backward()
        return loss.detach()
    return update


@pytest.mark.slow
def test_compiled_dt_update_equals_eager():
    eager_loss = _loss_module()
    compiled_loss = copy.deepcopy(eager_loss)
    eager, compiled = _update(eager_loss), torch.compile(_update(compiled_loss))
    for seed in (1, 2):  # the second step reuses the graph (same shapes)
        data = _cat_batch(seed)
        ref = eager(data.clone())
        out = compiled(data.clone())
        torch.testing.assert_close(out, ref, rtol=1e-4, atol=1e-5)
        pairs = list(zip(eager_loss.parameters(), compiled_loss.parameters()))
        # every parameter but GPT-2's unused token table gets a gradient, the same in both
        assert sum(a.grad is not None for a, _ in pairs) >= len(pairs) - 1
        assert sum(a.grad is None for a, _ in pairs) == sum(b.grad is None for _, b in pairs)
        for a, b in pairs:
            if a.grad is not None:
                torch.testing.assert_close(b.grad, a.grad, rtol=1e-3, atol=1e-5)
        with torch.no_grad():  # a plain SGD step on both, so step 2 starts from new weights
            for a, b in pairs:
                if a.grad is not None:
                    a -= 0.1 * a.grad
                    b -= 0.1 * a.grad
