"""DynamicsLoss: trains a DynamicsModel on the dataset's own transitions."""
from __future__ import annotations

from dataclasses import dataclass

from tensordict import TensorDict, TensorDictBase
from tensordict.nn import dispatch
from tensordict.utils import NestedKey
from torchrl.objectives.common import LossModule

from ..modules.dynamics import DynamicsModel

__all__ = ["DynamicsLoss"]


class DynamicsLoss(LossModule):
    """Mean squared error of a :class:`~torchrl_defog.modules.DynamicsModel` in its normalised units.

    The target of transition ``(s, a, s')`` is the normalised change ``(s' - s - delta_loc) /
    delta_scale``, and with a reward head the normalised reward; every member of an ensemble is
    fitted to every transition of the batch (they differ by their initialisation). The
    transitions are the dataset's own (``("next", "observation")`` is the frame the env returned
    after ``action``), so no pair crosses an episode end: feed it batches of
    :func:`~torchrl_defog.data.make_transition_buffer` with nothing dropped.

    Args:
        model (DynamicsModel): the model to train.

    Keyword Args:
        reward_coef (float): weight of the reward term (with a reward head). Defaults to 1.0.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_defog.modules import DynamicsModel
        >>> from torchrl_defog.objectives import DynamicsLoss
        >>> model = DynamicsModel(4, 2, hidden=16, depth=1, ensemble_size=2, predict_reward=True)
        >>> td = TensorDict({"observation": torch.randn(8, 4), "action": torch.rand(8, 2),
        ...                  "next": {"observation": torch.randn(8, 4), "reward": torch.randn(8, 1)}}, [8])
        >>> out = DynamicsLoss(model)(td)
        >>> sorted(out.keys())
        ['loss_dynamics', 'loss_reward']
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable tensordict keys (set with :meth:`set_keys`).

        Attributes:
            observation (NestedKey): the frame before the step. Defaults to ``"observation"``.
            action (NestedKey): the action of the step. Defaults to ``"action"``.
            next_observation (NestedKey): the frame after it. Defaults to ``("next", "observation")``.
            reward (NestedKey): the reward of the step. Defaults to ``("next", "reward")``.
        """

        observation: NestedKey = "observation"
        action: NestedKey = "action"
        next_observation: NestedKey = ("next", "observation")
        reward: NestedKey = ("next", "reward")

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys
    out_keys = ["loss_dynamics", "loss_reward"]

    def __init__(self, model: DynamicsModel, *, reward_coef: float = 1.0):
        if not isinstance(model, DynamicsModel):
            raise TypeError(f"DynamicsLoss expects a DynamicsModel, got {type(model).__name__}")
        super().__init__()
        self.model = model
        self.reward_coef = float(reward_coef)
        self._set_in_keys()

    def _set_in_keys(self):
        keys = self.tensor_keys
        self.in_keys = [keys.observation, keys.action, keys.next_observation] + (
            [keys.reward] if self.model.predict_reward else [])

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        self._set_in_keys()

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        keys, model = self.tensor_keys, self.model
        obs = tensordict.get(keys.observation)
        nxt = tensordict.get(keys.next_observation)
        out = model.members(obs, tensordict.get(keys.action))  # [E, *batch, D (+1)]
        d = model.observation_dim
        target = (nxt - obs - model.delta_loc) / model.delta_scale
        losses = {"loss_dynamics": (out[..., :d] - target).pow(2).mean()}
        if model.predict_reward:
            reward = (tensordict.get(keys.reward).reshape(*obs.shape[:-1], 1) - model.reward_loc) / model.reward_scale
            losses["loss_reward"] = self.reward_coef * (out[..., d:] - reward).pow(2).mean()
        return TensorDict(losses, batch_size=[])

