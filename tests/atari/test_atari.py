"""Atari: pixel datasets, CNN actor, training steps, evaluation with frames held exactly."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from torchrl_defog.datasets.atari import collect_atari_dataset, load_atari_dataset, stack_frames
from torchrl_defog.envs.atari import make_atari_env, preprocess_frame
from torchrl_defog.modules.atari import DiscreteDeFogActor, make_discrete_defog_policy

TINY_CFG = dict(n_embd=16, n_layer=1, n_head=1, n_inner=32, n_positions=64, resid_pdrop=0.0, attn_pdrop=0.0)


@pytest.fixture(scope="module")
def tiny_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("atari")
    collect_atari_dataset("breakout", "expert", episodes=2, max_episode_steps=120, out=root, seed=3)
    return root


def test_dataset_round_trip_uint8(tiny_root):
    import minari

    from torchrl_defog.data.minari import load_dataset, resolve_dataset_path

    td = load_atari_dataset("defog/breakout/expert-v0", root=tiny_root)
    assert td["observation"].dtype == torch.uint8 and td["observation"].shape == (240, 4, 84, 84)
    assert td["action"].shape == (240, 4) and bool((td["action"].sum(-1) == 1).all())
    # raw frames in the file equal the newest frame of each loaded stack (no JPEG loss)
    ds = minari.MinariDataset(resolve_dataset_path("defog/breakout/expert-v0", root=tiny_root))
    ep0 = next(iter(ds.iterate_episodes()))
    assert ep0.observations.dtype == np.uint8
    assert torch.equal(torch.from_numpy(ep0.observations[:120]), td["observation"][:120, -1])
    # stacks: oldest first, the first frame repeated at episode starts
    assert torch.equal(td["observation"][120, 0], td["observation"][120, 3])
    assert torch.equal(td["observation"][121, :3], td["observation"][120, 1:])
    assert td["episode"].tolist() == [0] * 120 + [1] * 120
    rtg = td["return_to_go"].squeeze(-1)
    r = td["next", "reward"].squeeze(-1)
    assert torch.allclose(rtg[:120], r[:120].flip(0).cumsum(0).flip(0))
    # the generic loader reads the same values (as float frames)
    g = load_dataset("defog/breakout/expert-v0", root=tiny_root)
    assert torch.equal(g["observation"].view(-1, 84, 84), td["observation"][:, -1].float())


def test_stack_frames_exact():
    f = torch.arange(4).view(4, 1, 1)
    assert stack_frames(f, 3).flatten(1).tolist() == [[0, 0, 0], [0, 0, 1], [0, 1, 2], [1, 2, 3]]


def test_dataset_frames_equal_env_frames():
    """The recorded preprocessing equals the TorchRL env pipeline's, frame stack included."""
    import ale_py
    import gymnasium as gym

    gym.register_envs(ale_py)
    raw = gym.make("ALE/Breakout-v5", obs_type="grayscale", frameskip=4)
    env = make_atari_env("breakout", [11])
    frames = [preprocess_frame(torch.from_numpy(raw.reset(seed=11)[0]))]
    td = env.reset()
    obs = [td["observation"][0]]
    for a in [1, 2, 2, 3, 0, 1]:
        frames.append(preprocess_frame(torch.from_numpy(raw.step(a)[0])))
        td["action"] = torch.nn.functional.one_hot(torch.tensor([a]), 4)
        td = env.step(td)["next"]
        obs.append(td["observation"][0])
    env.close()
    assert torch.equal(stack_frames(torch.stack(frames)), torch.stack(obs))


def _batch(b=2, k=5, n_actions=4):
    return TensorDict({
        "observation": torch.randint(0, 256, (b, k, 4, 84, 84), dtype=torch.uint8),
        "action": torch.nn.functional.one_hot(torch.randint(0, n_actions, (b, k)), n_actions).float(),
        "return_to_go": torch.rand(b, k, 1) * 10,
        "drop_span": torch.randint(0, 3, (b, k, 1)),
        "timestep": torch.arange(k).expand(b, k).unsqueeze(-1),
    }, [b, k])


def test_cnn_actor_shapes_and_no_tanh():
    net = DiscreteDeFogActor((4, 84, 84), 4, TINY_CFG, max_drop_span=4)
    conv = [m for m in net.transformer.frame_encoder.convs if isinstance(m, torch.nn.Conv2d)]
    assert [(c.out_channels, c.kernel_size[0], c.stride[0]) for c in conv] == [(32, 8, 4), (64, 4, 2), (64, 3, 1)]
    td = _batch()
    logits = net(td["observation"], td["action"], td["return_to_go"], td["drop_span"])
    assert logits.shape == (2, 5, 4)
    with torch.no_grad():
        net.action_layer.weight.mul_(100.0)
    big = net(td["observation"], td["action"], td["return_to_go"], td["drop_span"])
    assert big.abs().max() > 1.0  # raw logits, not squashed by tanh
    with pytest.raises(ValueError, match="observation must be"):
        net(torch.zeros(2, 5, 3, 84, 84), td["action"], td["return_to_go"])
    # argmax vs sampling by option
    pol = make_discrete_defog_policy(net, sample=False)
    out = pol(td.clone())
    assert torch.equal(out["action"].argmax(-1), out["logits"].argmax(-1))


def test_few_training_steps_reduce_loss(tiny_root):
    from torchrl_defog.configs import get_preset
    from torchrl_defog.data import make_defog_buffer
    from torchrl_defog.trainers import atari_recipe

    cfg = get_preset("breakout-expert-small", dataset_root=str(tiny_root), hidden=16, n_layer=1,
                     n_head=1, context_len=4, dropout=0.0)
    data, stats, _ = atari_recipe.load_data(cfg)
    torch.manual_seed(0)
    net, policy = atari_recipe.build_policy(cfg, stats)
    loss = atari_recipe.build_loss(cfg, policy)
    rb = make_defog_buffer(data, context_len=4, batch_size=4, drop_rate=0.8, update_interval=10, seed=0)
    batch = rb.sample()
    # train-time dropping replaces the frames: a dropped step reads the frame at index - span
    idx, span = batch["index"], batch["drop_span"].squeeze(-1)
    valid = batch["collector", "mask"]
    assert bool((span[valid] > 0).any())
    assert torch.equal(batch["observation"][valid], data["observation"][(idx - span)[valid]])
    opt = torch.optim.Adam(loss.parameters(), lr=3e-3)
    first = None
    for _ in range(15):
        out = loss(batch)["loss_cross_entropy"]
        first = float(out.detach()) if first is None else first
        opt.zero_grad()
        out.backward()
        opt.step()
    assert float(out) < first


def test_train_run_and_eval_sweep(tiny_root, tmp_path):
    from torchrl_defog.configs import get_preset
    from torchrl_defog.eval import evaluate_drop_rates
    from torchrl_defog.trainers.recipe import load_agent, train_run

    cfg = get_preset("breakout-expert-small", dataset_root=str(tiny_root), hidden=16, n_layer=1,
                     n_head=1, context_len=4, batch_size=2, steps=3, finetune_steps=2, warmup_steps=1,
                     update_interval=2, logger="none", checkpoint_every=0)
    paths = train_run(cfg, tmp_path / "run", progress=False)
    agent = load_agent(paths["final"])
    sweep = evaluate_drop_rates(agent.inference, "breakout", drop_rates=[0.0, 0.7], episodes=1,
                                max_steps=15, target_return=90.0, progress=False)
    assert [r["episodes"] for r in sweep.summary()] == [1, 1]


@pytest.mark.parametrize("rate", [0.0, 0.6])
def test_eval_episode_holds_frames_exactly(rate):
    """Dropped steps show exactly the last delivered stack (true stacks from a rate-0 twin)."""
    from torchrl_defog.eval.sweep import make_eval_env
    from torchrl_defog.drop import as_drop_process
    from torchrl_defog.trainers.atari_recipe import env_factory

    def make(r):
        return make_eval_env("ALE/Breakout-v5", [5], processes=[as_drop_process(r)], stream_ids=[1],
                             target_return=90.0, seed=0, env_factory=env_factory("breakout"))

    env, twin = make(rate), make(0.0)
    td, tw = env.reset(), twin.reset()
    last = td["observation"].clone()
    acts = [1, 2, 2, 3, 1, 0, 3, 3, 2, 1, 0, 2, 3, 1, 2, 0, 1, 3, 2, 2]
    dropped_any = False
    for a in acts:
        action = torch.nn.functional.one_hot(torch.tensor([a]), 4)
        td["action"], tw["action"] = action, action.clone()
        td, tw = env.step(td)["next"], twin.step(tw)["next"]
        dropped = bool(td["frame_dropped"].item())
        dropped_any |= dropped
        if dropped:
            assert torch.equal(td["observation"], last)
            assert int(td["drop_span"]) > 0
        else:
            assert torch.equal(td["observation"], tw["observation"])
            assert int(td["drop_span"]) == 0
            last = td["observation"].clone()
    assert dropped_any == (rate > 0)
    env.close()
    twin.close()


def test_linear_drop_schedule_from_config():
    from torchrl_defog.configs import get_preset
    from torchrl_defog.drop import LinearDropRate
    from torchrl_defog.trainers.recipe import drop_schedule

    cfg = get_preset("breakout-expert-small")
    sched = drop_schedule(cfg)
    assert isinstance(sched, LinearDropRate)
    n = cfg.steps // cfg.update_interval
    assert sched(0).p == 0.0 and abs(sched(n).p - 0.8) < 1e-9 and abs(sched(n // 2).p - 0.4) < 1e-9
    assert drop_schedule(get_preset("hopper-medium-small")) == 0.5  # MuJoCo unchanged
    p = get_preset("breakout-expert")
    assert (p.n_layer, p.n_head, p.hidden, p.context_len, p.batch_size, p.lr, p.weight_decay, p.grad_clip) == (
        6, 8, 128, 30, 128, 6e-4, 0.1, 1.0)


def test_collect_cli_tiny(tmp_path, capsys):
    from torchrl_defog.cli import main

    assert main(["collect", "--env", "breakout", "--level", "mixed", "--tiny", "--out", str(tmp_path),
                 "--no-progress"]) == 0
    assert "defog/breakout/mixed-v0" in capsys.readouterr().out
    td = load_atari_dataset("defog/breakout/mixed-v0", root=tmp_path)
    assert td["episode"].max() == 1
