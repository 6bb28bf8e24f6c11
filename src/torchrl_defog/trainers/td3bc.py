"""TD3+BC baselines of the paper: on clean data (``method="td3bc"``) and on frame-dropped data
(``method="td3bc_masked"``, Appendix C.1: the agent learns on the observations it holds).

The pieces are TorchRL's: a deterministic :class:`~torchrl.modules.Actor` and twin
:class:`~torchrl.modules.ValueOperator` critics, :class:`~torchrl.objectives.TD3BCLoss` and
:class:`~torchrl.objectives.SoftUpdate` target networks. The data is the DeFog replay buffer
(:func:`~torchrl_defog.data.make_transition_buffer`: one-step windows with ``drop_next=True``,
as ``[B]`` transitions), so both ends of a transition are what the agent holds under the same drop mask
(for ``td3bc`` nothing is dropped). Training runs in :class:`~torchrl_defog.trainers.OfflineTrainer`
with the usual hooks, so checkpoints, ``--resume`` and Ctrl-C behave as for DeFog.

One update is TD3's (Fujimoto et al., 2018; TD3+BC, Fujimoto & Gu, 2021): the critic step, then
every ``policy_freq`` steps the actor step on the *updated* critic and the target update. The
trainer's own optimiser step is the critic step (its loss module is :class:`TD3BCCriticLoss`);
:class:`TD3BCActorHook` does the delayed actor step after it. Both use one Adam with an actor and
a critic parameter group; a parameter whose gradient is ``None`` is skipped by Adam, so this is
exactly two separate Adam optimisers, with a single state dict to checkpoint. TorchRL's losses keep
the two apart: the actor loss reads detached critic parameters, the critic target is computed
under ``no_grad``.
"""
from __future__ import annotations

from typing import Optional

import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn

__all__ = [
    "TD3BC_METHODS",
    "make_td3bc_actor",
    "make_td3bc_critic",
    "make_td3bc_loss",
    "build_td3bc_actor",
    "TD3BCCriticLoss",
    "TD3BCActorHook",
    "to_transitions",
    "check_transition_data",
]

TD3BC_METHODS = ("td3bc", "td3bc_masked")


class _Standardize(nn.Module):
    """``(obs - loc) / scale`` with the dataset's statistics as buffers (saved with the model)."""

    def __init__(self, loc: torch.Tensor, scale: torch.Tensor):
        super().__init__()
        self.register_buffer("loc", torch.as_tensor(loc, dtype=torch.float32).clone())
        self.register_buffer("scale", torch.as_tensor(scale, dtype=torch.float32).clone())

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return (obs - self.loc) / self.scale


class _Rescale(nn.Module):
    """Maps tanh's ``[-1, 1]`` onto ``[low, high]``."""

    def __init__(self, low: torch.Tensor, high: torch.Tensor):
        super().__init__()
        low, high = torch.as_tensor(low, dtype=torch.float32), torch.as_tensor(high, dtype=torch.float32)
        self.register_buffer("scale", (high - low) / 2)
        self.register_buffer("loc", (high + low) / 2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.scale + self.loc


def _mlp(in_dim: int, out_dim: int, hidden: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Linear(in_dim, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, out_dim)
    )


class _Critic(nn.Module):
    def __init__(self, norm: _Standardize, obs_dim: int, act_dim: int, hidden: int):
        super().__init__()
        self.norm, self.net = norm, _mlp(obs_dim + act_dim, 1, hidden)

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([self.norm(obs), action], -1))


def _as_bounds(action_low, action_high):
    low = torch.as_tensor(action_low, dtype=torch.float32).reshape(-1)
    high = torch.as_tensor(action_high, dtype=torch.float32).reshape(-1)
    if low.shape != high.shape or not bool((high > low).all()):
        raise ValueError(
            f"action bounds must have one shape with high > low, got action_low={low.tolist()} "
            f"and action_high={high.tolist()}"
        )
    return low, high


def make_td3bc_actor(
    obs_mean, obs_std, action_low, action_high, *, hidden: int = 256, observation_key="observation",
):
    """TD3+BC's deterministic actor as a TorchRL :class:`~torchrl.modules.Actor`.

    ``observation -> standardise (dataset mean / std) -> MLP(hidden, hidden) -> tanh -> [low, high]``,
    written to ``"action"``. The statistics are buffers, so the module is self-contained: in the
    frame-dropping evaluation it reads the held ``"observation"`` the env delivers and needs no
    other input (no context, no drop span, no return-to-go).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_defog.trainers.td3bc import make_td3bc_actor
        >>> actor = make_td3bc_actor(torch.zeros(11), torch.ones(11), -torch.ones(3),
        ...                          torch.ones(3), hidden=32)
        >>> td = actor(TensorDict({"observation": torch.randn(4, 11)}, [4]))
        >>> td["action"].shape, bool((td["action"].abs() <= 1).all())
        (torch.Size([4, 3]), True)
    """
    from torchrl.data import Bounded
    from torchrl.modules import Actor

    low, high = _as_bounds(action_low, action_high)
    obs_dim, act_dim = int(torch.as_tensor(obs_mean).numel()), low.numel()
    net = nn.Sequential(_Standardize(obs_mean, obs_std), _mlp(obs_dim, act_dim, hidden), nn.Tanh(), _Rescale(low, high))
    spec = Bounded(low, high, (act_dim,))
    return Actor(net, in_keys=[observation_key], out_keys=["action"], spec=spec)


def make_td3bc_critic(obs_mean, obs_std, act_dim: int, *, hidden: int = 256, observation_key="observation"):
    """One ``Q(observation, action)`` critic (TD3BCLoss makes the twin), writing
    ``"state_action_value"``; it standardises the observation like the actor."""
    from torchrl.modules import ValueOperator

    obs_dim = int(torch.as_tensor(obs_mean).numel())
    net = _Critic(_Standardize(obs_mean, obs_std), obs_dim, int(act_dim), hidden)
    return ValueOperator(net, in_keys=[observation_key, "action"])


def make_td3bc_loss(
    actor,
    critic,
    *,
    alpha: float = 2.5,
    policy_noise: float = 0.2,
    noise_clip: float = 0.5,
    gamma: float = 0.99,
):
    """TorchRL's ``TD3BCLoss`` (twin critics, MSE critic loss as in TD3+BC) with a TD(0) target."""
    from torchrl.objectives import TD3BCLoss

    loss = TD3BCLoss(
        actor, critic, action_spec=actor.spec["action"], policy_noise=policy_noise, noise_clip=noise_clip,
        alpha=alpha, loss_function="l2",
    )
    loss.make_value_estimator(gamma=gamma)
    return loss


def build_td3bc_actor(cfg, stats, model_kwargs: Optional[dict] = None):
    """The actor of a TD3+BC run from its config and dataset statistics (checkpoint loading)."""
    hidden = (model_kwargs or {}).get("hidden", cfg.td3bc_hidden)
    return make_td3bc_actor(stats.obs_mean, stats.obs_std, stats.action_low, stats.action_high, hidden=int(hidden))


def to_transitions(batch: TensorDictBase) -> TensorDictBase:
    """``[B, 1]`` one-step windows of :func:`~torchrl_defog.data.make_defog_buffer` -> ``[B]``
    transitions (an ``OfflineTrainer`` ``batch_process`` op); ``[B]`` batches (of
    :func:`~torchrl_defog.data.make_transition_buffer`) pass through."""
    if batch.ndim == 1:
        return batch
    if batch.ndim != 2 or batch.shape[1] != 1:
        raise ValueError(
            f"to_transitions expects [batch, 1] windows (make_defog_buffer(context_len=1)), got "
            f"batch_size {tuple(batch.shape)}"
        )
    return batch.squeeze(1)


class TD3BCCriticLoss(nn.Module):
    """The critic half of ``TD3BCLoss`` as a loss module: its output holds one ``loss_*`` entry,
    ``"loss_qvalue"``, so the trainer's optimiser step is the critic step.

    The wrapped ``TD3BCLoss`` is a submodule: the trainer's checkpoint holds the actor, the critics
    and both target networks.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_defog.trainers.td3bc import (
        ...     TD3BCCriticLoss, make_td3bc_actor, make_td3bc_critic, make_td3bc_loss)
        >>> actor = make_td3bc_actor(torch.zeros(3), torch.ones(3), -torch.ones(2),
        ...                          torch.ones(2), hidden=8)
        >>> critic = make_td3bc_critic(torch.zeros(3), torch.ones(3), 2, hidden=8)
        >>> loss = TD3BCCriticLoss(make_td3bc_loss(actor, critic))
        >>> n = 5
        >>> batch = TensorDict({
        ...     "observation": torch.randn(n, 3), "action": torch.rand(n, 2) * 2 - 1,
        ...     ("next", "observation"): torch.randn(n, 3),
        ...     ("next", "reward"): torch.randn(n, 1),
        ...     ("next", "done"): torch.zeros(n, 1, dtype=torch.bool),
        ...     ("next", "terminated"): torch.zeros(n, 1, dtype=torch.bool),
        ... }, [n])
        >>> sorted(loss(batch).keys())
        ['loss_qvalue', 'q_pred', 'q_target']
    """

    def __init__(self, td3bc_loss):
        super().__init__()
        self.td3bc = td3bc_loss

    def forward(self, batch: TensorDictBase) -> TensorDictBase:
        loss, meta = self.td3bc.qvalue_loss(batch)
        return TensorDict(
            {"loss_qvalue": loss, "q_pred": meta["pred_value"].mean(), "q_target": meta["target_value"].mean()}, []
        )


class TD3BCActorHook:
    """TD3's delayed policy update for :class:`~torchrl_defog.trainers.OfflineTrainer`.

    After every ``policy_freq``-th optimiser (critic) step it computes ``TD3BCLoss.actor_loss`` on
    the same batch with the updated critic, steps the trainer's optimiser with only the actor's
    gradients (the critic's are cleared first and the actor loss reads detached critic
    parameters), then moves the target networks with ``target_updater`` (``SoftUpdate``). The
    schedule follows ``trainer.step``, so a resumed run repeats it exactly. The last actor-loss
    values are added to every step's logs (``loss_actor``, ``bc_loss``, ``lmbd``, ``q_actor``).

    Register it after the op that makes the batch (``to_transitions``): it keeps the batch the loss
    saw.
    """

    def __init__(self, td3bc_loss, target_updater, policy_freq: int = 2):
        if int(policy_freq) < 1:
            raise ValueError(f"policy_freq must be >= 1, got {policy_freq!r}")
        self.td3bc = td3bc_loss
        self.target_updater = target_updater
        self.policy_freq = int(policy_freq)
        self._batch = None
        self.last: dict = {}

    def register(self, trainer) -> None:
        trainer.register_op("batch_process", self._keep)
        trainer.register_op("post_optim", self._maybe_update_actor)
        trainer.register_op("post_step", self._log)

    def _keep(self, batch):
        self._batch = batch
        return batch

    def _maybe_update_actor(self, trainer) -> None:
        if trainer.step % self.policy_freq:
            return
        trainer.optimizer.zero_grad(set_to_none=True)
        loss, meta = self.td3bc.actor_loss(self._batch)
        if not torch.isfinite(loss):
            raise FloatingPointError(f"non-finite actor loss {float(loss)} at step {trainer.step}")
        loss.backward()
        trainer.optimizer.step()
        trainer.optimizer.zero_grad(set_to_none=True)
        self.target_updater.step()
        self.last = {
            "loss_actor": float(loss.detach()),
            "bc_loss": float(meta["bc_loss"]),
            "lmbd": float(meta["lmbd"]),
            "q_actor": float(meta["state_action_value_actor"].mean()),
        }

    def _log(self, trainer, logs) -> None:
        logs.update(self.last)

    def state_dict(self) -> dict:
        return {"last": dict(self.last)}  # logged until the next actor step: a resumed run logs it too

    def load_state_dict(self, state) -> None:
        self.last = dict(state.get("last", {}))


def _optimizer(td3bc_loss, lr: float) -> torch.optim.Optimizer:
    """Adam (no weight decay, TD3+BC's) with one actor and one critic parameter group."""
    return torch.optim.Adam(
        [
            {"params": list(td3bc_loss.actor_network_params.values(True, True)), "lr": lr},
            {"params": list(td3bc_loss.qvalue_network_params.values(True, True)), "lr": lr},
        ]
    )


def check_transition_data(method: str, data) -> None:
    """TD3+BC's MLPs need flat observations and continuous actions (MuJoCo)."""
    obs, act = data["observation"], data["action"]
    if obs.ndim != 2 or act.ndim != 2 or not act.is_floating_point():
        raise ValueError(
            f"method {method!r} needs flat observations and continuous actions (MuJoCo), got "
            f"observation {tuple(obs.shape[1:])} and action {tuple(act.shape[1:])} of dtype {act.dtype}"
        )


_MOVED = {
    "train_td3bc": "TD3+BC runs are torchrl_defog.trainers.recipe.train_run(cfg, out_dir) with "
                   "cfg.method 'td3bc' or 'td3bc_masked' (the method object: "
                   "torchrl_defog.trainers.algorithms.TD3BCMethod)",
}


def __getattr__(name: str):
    if name in _MOVED:
        raise AttributeError(f"torchrl_defog.trainers.td3bc.{name} moved: {_MOVED[name]}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
