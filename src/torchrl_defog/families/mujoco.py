"""The MuJoCo family: gymnasium MuJoCo tasks (Hopper, HalfCheetah, Walker2d, ...) with flat
observations and continuous actions, D4RL-like Minari datasets.

It is also the default family: an env name no registered family owns is treated as a gymnasium
env with flat observations and a box action space (a Minari hub dataset's env, say).
"""
from __future__ import annotations

from typing import Optional, Tuple

from .base import EnvFamily, trunk_kwargs

__all__ = ["MuJoCoFamily"]


class MuJoCoFamily(EnvFamily):
    """Flat observations, continuous actions: :class:`~torchrl_defog.modules.DeFogActor`
    (deterministic head, ``DTLoss``) or :class:`~torchrl_defog.modules.OnlineDeFogActor`
    (Gaussian head, ``OnlineDTLoss``), evaluation in gymnasium envs.

    Examples:
        >>> from torchrl_defog.families import get_family
        >>> fam = get_family("mujoco")
        >>> fam.owns("hopper"), fam.owns("Walker2d-v5"), fam.owns("breakout")
        (True, True, False)
        >>> fam.env_entry("hopper").env_id
        'Hopper-v5'
    """

    name = "mujoco"
    continuous_actions = True
    supports_online = True
    supports_render = True

    def owns(self, env: str) -> bool:
        from ..datasets.registry import ENVS

        key = str(env).lower()
        return key in ENVS or any(e.env_id.lower() == key for e in ENVS.values())

    def env_entry(self, env: str):
        from ..datasets.registry import env_entry

        return env_entry(env)

    def load_data(self, cfg):
        from ..data import DatasetStats, load_dataset
        from ..data.minari import dataset_info

        # env known: the dataset's spaces must fit the env, checked before any episode is read
        data = load_dataset(cfg.dataset_id, root=cfg.dataset_root, env=cfg.env if self.owns(cfg.env) else None)
        info = dataset_info(cfg.dataset_id, root=cfg.dataset_root)
        stats = DatasetStats.from_dataset(data, info=info)  # action bounds from the action space
        # the dataset's own reference returns travel with the checkpoint (defog eval normalises with them)
        stats.ref_min_score = getattr(info, "ref_min_score", None)
        stats.ref_max_score = getattr(info, "ref_max_score", None)
        return data, stats, info

    def model_kwargs(self, cfg, stats) -> dict:
        return dict(state_dim=int(stats.obs_dim), action_dim=int(stats.act_dim), **trunk_kwargs(cfg))

    def sequence_policy(self, cfg, stats, model_kwargs: dict, *, drop_span_key: Optional[str]):
        import torch

        from ..modules import DeFogActor, OnlineDeFogActor, make_defog_policy

        kw = dict(model_kwargs)
        state_dim, action_dim, config = kw.pop("state_dim"), kw.pop("action_dim"), kw.pop("config")
        cls = OnlineDeFogActor if cfg.head == "gaussian" else DeFogActor
        net = cls(
            state_dim, action_dim, config,
            obs_loc=torch.as_tensor(stats.obs_mean, dtype=torch.float32),
            obs_scale=torch.as_tensor(stats.obs_std, dtype=torch.float32),
            **kw,
        )
        return net, make_defog_policy(net, drop_span_key=drop_span_key, timestep_key="timestep")

    def sequence_loss(self, cfg, policy, stats):
        """TorchRL's ``OnlineDTLoss`` (Gaussian head, the paper) or ``DTLoss`` (deterministic)."""
        from torchrl.objectives import DTLoss, OnlineDTLoss

        if cfg.head == "gaussian":
            # TorchRL's sota odt.py values: alpha 0.1, target entropy -action_dim
            return OnlineDTLoss(policy, alpha_init=0.1, target_entropy=-float(stats.act_dim))
        return DTLoss(policy, loss_function="l2")

    def probe_dims(self, env: str, stats) -> Tuple[int, int]:
        import gymnasium as gym
        import numpy as np

        probe = gym.make(self.env_entry(env).env_id)
        try:
            return int(np.prod(probe.observation_space.shape)), int(probe.action_space.shape[0])
        finally:
            probe.close()
