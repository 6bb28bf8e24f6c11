"""The Atari family: ALE games with pixel observations and discrete actions.

Same straight line as MuJoCo, with pixel parts:

- data: :func:`~torchrl_defog.datasets.atari.load_atari_dataset` (``uint8 [N, 4, 84, 84]`` frame
  stacks, one-hot actions). ``make_defog_buffer``'s ``FrameDropStorage`` reads the observation
  AND the return-to-go at ``index - drop_span``, so train-time dropping replaces the frames too
  (the authors' Atari code replaced only the return-to-go);
- model: :class:`~torchrl_defog.modules.atari.DiscreteDeFogActor` (Nature-DQN CNN, categorical
  head without ``tanh``), actions sampled from the softmax at evaluation, or the argmax
  (:meth:`AtariFamily.sequence_policy`'s ``sample``);
- loss: :class:`~torchrl_defog.objectives.DiscreteDTLoss` (cross-entropy);
- drop rate: the paper's linear 0 -> 0.8 schedule comes from ``RunConfig.drop_rate_start``;
- evaluation env: :meth:`AtariFamily.env_factory` (preprocessed ALE, raw game scores).
"""
from __future__ import annotations

import functools
from typing import Optional, Tuple

from .base import EnvFamily, trunk_kwargs

__all__ = ["AtariFamily", "cross_entropy_dt_loss"]


def _make_env(game, env_seeds):
    from ..envs.atari import make_atari_env

    return make_atari_env(game, env_seeds)


def cross_entropy_dt_loss(policy):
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


class AtariFamily(EnvFamily):
    """Pixels and discrete actions; no online stage, no TD3+BC.

    Examples:
        >>> from torchrl_defog.families import get_family
        >>> fam = get_family("atari")
        >>> fam.owns("breakout"), fam.owns("ALE/Qbert-v5"), fam.owns("hopper")
        (True, True, False)
    """

    name = "atari"
    continuous_actions = False
    supports_online = False
    frame_shape = (4, 84, 84)

    def owns(self, env: str) -> bool:
        from ..datasets.registry import ATARI_ENVS

        key = str(env).lower()
        return key in ATARI_ENVS or any(e.env_id.lower() == key for e in ATARI_ENVS.values())

    def env_entry(self, env: str):
        from ..datasets.registry import env_entry

        return env_entry(env)

    def load_data(self, cfg):
        import torch

        from ..data import DatasetStats
        from ..data.minari import dataset_info
        from ..datasets.atari import load_atari_dataset

        data = load_atari_dataset(cfg.dataset_id, root=cfg.dataset_root)
        info = dataset_info(cfg.dataset_id, root=cfg.dataset_root)
        # per-pixel moments are not used (the encoder divides by 255): keep the stats small
        light = data.exclude("observation").set("observation", torch.zeros(data.numel(), 1))
        n = data["action"].shape[-1]
        stats = DatasetStats.from_dataset(light, action_low=[0.0] * n, action_high=[1.0] * n)
        return data, stats, info

    def model_kwargs(self, cfg, stats, frame_shape=None) -> dict:
        return dict(frame_shape=tuple(frame_shape or self.frame_shape), n_actions=int(stats.act_dim),
                    **trunk_kwargs(cfg))

    def sequence_policy(self, cfg, stats, model_kwargs: dict, *, drop_span_key: Optional[str], sample: bool = True):
        """``(net, policy)``: a :class:`DiscreteDeFogActor` and its one-hot categorical policy.

        ``sample=True`` (default, as the Decision Transformer's Atari evaluation) samples actions
        from the softmax; ``False`` takes the argmax. Wrap a call in
        ``tensordict.nn.set_interaction_type("mode")`` for argmax actions from a loaded agent. (A
        small CPU-trained model under argmax rarely presses FIRE, which Breakout needs to serve
        the ball, and stalls.)
        """
        from ..modules.atari import DiscreteDeFogActor, make_discrete_defog_policy

        kw = dict(model_kwargs)
        frame_shape, n_actions, config = kw.pop("frame_shape"), kw.pop("n_actions"), kw.pop("config")
        net = DiscreteDeFogActor(frame_shape, n_actions, config, **kw)
        policy = make_discrete_defog_policy(net, sample=sample, drop_span_key=drop_span_key, timestep_key="timestep")
        return net, policy

    def sequence_loss(self, cfg, policy, stats):
        return cross_entropy_dt_loss(policy)

    def env_factory(self, env: str):
        """``env_seeds -> batched preprocessed ALE env`` for ``evaluate_drop_rates(env_factory=...)``."""
        return functools.partial(_make_env, self.env_entry(env).name)

    def probe_dims(self, env: str, stats) -> Tuple[int, int]:
        import ale_py
        import gymnasium as gym

        gym.register_envs(ale_py)
        probe = gym.make(self.env_entry(env).env_id)
        try:  # frames are preprocessed: the observation size is the checkpoint's own
            return int(stats.obs_dim), int(probe.action_space.n)
        finally:
            probe.close()
