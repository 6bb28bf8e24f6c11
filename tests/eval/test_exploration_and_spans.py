"""Evaluation acts deterministically by default (a TorchRL actor whose default interaction is
random gives the same returns twice), and a DeFog policy refuses inputs without its drop span."""
from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import InteractionType, TensorDictModule
from torchrl.modules import NormalParamExtractor, ProbabilisticActor, TanhNormal

from torchrl_defog.eval import evaluate_drop_rates
from torchrl_defog.modules import DeFogActor, make_defog_policy


def _random_default_actor(seed=0):
    """A ProbabilisticActor built as TorchRL's IQL / CQL scripts build it: it samples by default."""
    torch.manual_seed(seed)
    net = torch.nn.Sequential(torch.nn.Linear(11, 6), NormalParamExtractor())
    module = TensorDictModule(net, in_keys=["observation"], out_keys=["loc", "scale"])
    return ProbabilisticActor(module, in_keys=["loc", "scale"], out_keys=["action"], distribution_class=TanhNormal,
                              default_interaction_type=InteractionType.RANDOM)


def _sweep(actor, **kw):
    return evaluate_drop_rates(actor, "hopper", drop_rates=[0.0, 0.5], episodes=2, seed=3, max_steps=25,
                               target_return=3600.0, progress=False, **kw)


def test_evaluation_is_deterministic_by_default():
    actor = _random_default_actor()
    a, b = _sweep(actor), _sweep(actor)
    assert [e["return"] for e in a.episodes] == [e["return"] for e in b.episodes]
    # asked for, the actor samples: two calls differ
    torch.manual_seed(1)
    c = _sweep(actor, exploration_type="random")
    torch.manual_seed(2)
    d = _sweep(actor, exploration_type="random")
    assert [e["return"] for e in c.episodes] != [e["return"] for e in d.episodes]
    with pytest.raises(ValueError, match="exploration_type must be one of"):
        _sweep(actor, exploration_type="greedy")


def _policy(**kw):
    cfg = DeFogActor.default_config()
    cfg.n_embd, cfg.n_layer, cfg.n_head, cfg.n_inner = 16, 1, 1, 32
    return make_defog_policy(DeFogActor(4, 2, cfg), **kw)


def _td(span_key=None):
    d = {"observation_cat": torch.randn(2, 3, 4), "action_cat": torch.zeros(2, 3, 2),
         "return_to_go_cat": torch.randn(2, 3, 1)}
    if span_key:
        d[span_key] = torch.ones(2, 3, 1, dtype=torch.long)
    return TensorDict(d, [2, 3])


KEYS = dict(observation_key="observation_cat", action_key="action_cat", return_to_go_key="return_to_go_cat",
            drop_span_key="drop_span_cat")


def test_missing_drop_span_is_refused_in_one_line():
    policy = _policy(**KEYS)
    with pytest.raises(KeyError) as err:
        policy(_td())
    msg = str(err.value)
    assert "\n" not in msg and "'drop_span_cat'" in msg and "CatFrames" in msg and "RenameTransform" in msg
    assert policy(_td("drop_span_cat"))["action"].shape == (2, 3, 2)


def test_span_free_operation_when_asked():
    cfg = DeFogActor.default_config()
    cfg.n_embd, cfg.n_layer, cfg.n_head, cfg.n_inner = 16, 1, 1, 32
    net = DeFogActor(4, 2, cfg).eval()
    lenient = make_defog_policy(net, **KEYS, allow_missing_drop_span=True)
    span_free = make_defog_policy(net, **{**KEYS, "drop_span_key": None})
    td = _td()
    # without its span entry the model runs as a vanilla DT input: no drop-span embedding at all
    assert torch.equal(lenient(td.clone())["action"], span_free(td.clone())["action"])
    with_span = lenient(_td("drop_span_cat").update({k: td[k] for k in td.keys()}))
    assert not torch.equal(with_span["action"], span_free(td.clone())["action"])
    # the check adds no state: checkpoints of either load into the other
    assert set(make_defog_policy(net, **KEYS).state_dict()) == set(lenient.state_dict())
