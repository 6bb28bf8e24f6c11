"""The Atari pieces of the recipe (``train_run`` / ``load_agent`` dispatch here for ALE games).

Same straight line as MuJoCo, with pixel parts:

- data: :func:`~torchrl_defog.datasets.atari.load_atari_dataset` (``uint8 [N, 4, 84, 84]`` frame
  stacks, one-hot actions). ``make_defog_buffer``'s ``FrameDropStorage`` reads the observation
  AND the return-to-go at ``index - drop_span``, so train-time dropping replaces the frames too
  (the authors' Atari code replaced only the return-to-go);
- model: :class:`~torchrl_defog.modules.atari.DiscreteDeFogActor` (Nature-DQN CNN, categorical
  head without ``tanh``), actions sampled from the softmax at evaluation, or the argmax
  (:func:`build_policy`'s ``sample``);
- loss: :class:`~torchrl_defog.objectives.DiscreteDTLoss` (cross-entropy);
- drop rate: the paper's linear 0 -> 0.8 schedule comes from ``RunConfig.drop_rate_start``
  (see :func:`~torchrl_defog.trainers.recipe.drop_schedule`);
- evaluation env: :func:`env_factory` (preprocessed ALE, raw game scores) for
  :func:`~torchrl_defog.eval.evaluate_drop_rates`.
"""
from __future__ import annotations

import functools

import torch

__all__ = ["load_data", "model_kwargs", "build_policy", "build_loss", "env_factory"]


def load_data(cfg):
    """(data, stats, info) of ``cfg``'s Atari dataset."""
    from ..data import DatasetStats
    from ..data.minari import dataset_info
    from ..datasets.atari import load_atari_dataset

    data = load_atari_dataset(cfg.dataset_id, root=cfg.dataset_root)
    info = dataset_info(cfg.dataset_id, root=cfg.dataset_root)
    # per-pixel moments are not used (the encoder divides by 255): keep the stats small
    light = data.exclude("observation").set("observation", torch.zeros(data.numel(), 1))
    stats = DatasetStats.from_dataset(light, action_low=[0.0] * data["action"].shape[-1],
                                      action_high=[1.0] * data["action"].shape[-1])
    return data, stats, info


def model_kwargs(cfg, stats, frame_shape=(4, 84, 84)) -> dict:
    from .recipe import trunk_kwargs

    return dict(frame_shape=tuple(frame_shape), n_actions=int(stats.act_dim), **trunk_kwargs(cfg))


def build_policy(cfg, stats, kwargs=None, *, sample: bool = True):
    """(net, policy): a :class:`DiscreteDeFogActor` and its one-hot categorical policy.

    ``method="dt"`` reads no drop span (vanilla DT input). ``sample=True`` (default, as the
    Decision Transformer's Atari evaluation) samples actions from the softmax; ``False`` takes
    the argmax. Wrap a call in ``tensordict.nn.set_interaction_type("mode")`` for argmax
    actions from a loaded agent. (A small CPU-trained model under argmax rarely presses FIRE,
    which Breakout needs to serve the ball, and stalls.)
    """
    from ..modules.atari import DiscreteDeFogActor, make_discrete_defog_policy

    kw = dict(kwargs or model_kwargs(cfg, stats))
    frame_shape, n_actions, config = kw.pop("frame_shape"), kw.pop("n_actions"), kw.pop("config")
    net = DiscreteDeFogActor(frame_shape, n_actions, config, **kw)
    policy = make_discrete_defog_policy(
        net, sample=sample, drop_span_key="drop_span" if cfg.method == "defog" else None,
        timestep_key="timestep",
    )
    return net, policy


def build_loss(cfg, policy):
    """:class:`~torchrl_defog.objectives.DiscreteDTLoss`, its output named ``loss_cross_entropy``
    (the trainer sums TorchRL's ``loss_*`` entries)."""
    from tensordict import TensorDict

    from ..objectives import DiscreteDTLoss

    class CrossEntropyDTLoss(DiscreteDTLoss):
        @property
        def out_keys(self):
            return ["loss_cross_entropy"]

        def forward(self, tensordict):
            return TensorDict(loss_cross_entropy=super().forward(tensordict)["loss"])

    return CrossEntropyDTLoss(policy)


def _make_env(game, env_seeds):
    from ..envs.atari import make_atari_env

    return make_atari_env(game, env_seeds)


def env_factory(game: str):
    """``env_seeds -> batched preprocessed ALE env`` for ``evaluate_drop_rates(env_factory=...)``."""
    return functools.partial(_make_env, game)
