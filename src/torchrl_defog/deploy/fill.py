"""The predicted-frame fill of the deploy path: a lost or late frame rolled forward by a dynamics model.

:class:`PredictedFill` is the part of :class:`~torchrl_defog.deploy.DeFogStep` that turns the
frame the policy sees into the model's estimate of the current one, the deploy twin of
:class:`~torchrl_defog.envs.PredictedFrameTransform`:

- a frame that arrives on time is shown as it is;
- a frame that arrives ``a`` steps late is rolled forward through the ``a`` actions sent since it
  was taken (``model.rollout(frame, actions_since)[..., -1, :]``);
- a lost frame (or one older than the frame already held) is the previous step's estimate moved
  one step forward with the action just sent.

The rows of a batch roll different numbers of steps at once (a masked loop as long as the
longest). Eagerly the loop runs exactly that many model steps (none when every frame is on
time); in a ``torch.export`` program it is a ``torch.while_loop`` (the same count, decided at
run time); under ``torch.jit.trace`` (which cannot branch on data) it always runs ``history``
masked steps, so a TorchScript file with a predictor is correct but slower.
"""
from __future__ import annotations

from pathlib import Path
from typing import Optional, Union

import torch
from torch import nn

from ..modules.dynamics import DynamicsModel

__all__ = ["PredictedFill", "resolve_predictor"]


def resolve_predictor(predictor: Union[DynamicsModel, str, Path, None]) -> Optional[DynamicsModel]:
    """``predictor`` as a :class:`~torchrl_defog.modules.DynamicsModel` (a path is loaded with
    :meth:`DynamicsModel.from_checkpoint`, weights only); ``None`` stays ``None``."""
    if predictor is None or isinstance(predictor, DynamicsModel):
        return predictor
    if isinstance(predictor, (str, Path)):
        path = Path(predictor)
        if not path.is_file():
            raise FileNotFoundError(f"no dynamics-model checkpoint at {path} (train one with `defog dynamics`)")
        return DynamicsModel.from_checkpoint(path)
    raise TypeError(f"predictor must be a DynamicsModel or the path of its checkpoint (dynamics.pt), "
                    f"got {type(predictor).__name__}")


class PredictedFill(nn.Module):
    """Rolls each row's frame forward through its own number of the actions sent since.

    ``forward(base [N, D], steps int64 [N], sent_actions [N, H, A]) -> [N, D]``: row ``i`` is
    ``base[i]`` rolled through ``sent_actions[i, steps[i] - 1], ..., sent_actions[i, 0]`` (index 0
    is the newest action, sent at the previous step), unchanged where ``steps[i] == 0``.

    Args:
        model (DynamicsModel): the one-step model (put in eval mode).
        observation_dim (int), action_dim (int): the policy's; a model for other sizes raises
            ``ValueError`` naming both.
        history (int): the number of sent actions kept (``H``); longer rollouts are cut to it.

    Examples:
        >>> import torch
        >>> from torchrl_defog.modules import DynamicsModel
        >>> from torchrl_defog.deploy.fill import PredictedFill
        >>> _ = torch.manual_seed(0)
        >>> model = DynamicsModel(4, 2, hidden=16, depth=1)
        >>> fill = PredictedFill(model, 4, 2, history=5)
        >>> frame, sent = torch.randn(1, 4), torch.rand(1, 5, 2)   # sent[:, 0]: the newest action
        >>> out = fill(frame, torch.tensor([3]), sent)             # a frame 3 steps old
        >>> ref = model.rollout(frame, sent[:, :3].flip(1))[:, -1]  # through the 3 actions since
        >>> torch.allclose(out, ref)
        True
    """

    def __init__(self, model: DynamicsModel, observation_dim: int, action_dim: int, *, history: int):
        super().__init__()
        if not isinstance(model, DynamicsModel):
            raise TypeError(f"predictor must be a DynamicsModel, got {type(model).__name__}")
        if (model.observation_dim, model.action_dim) != (int(observation_dim), int(action_dim)):
            raise ValueError(
                f"the predictor does not fit the policy: the predictor takes observations of size "
                f"{model.observation_dim} and actions of size {model.action_dim}, the policy observations of "
                f"size {int(observation_dim)} and actions of size {int(action_dim)} (train the predictor on "
                "the policy's env with `defog dynamics`)"
            )
        self.model = model.eval()
        self.history = int(history)

    def _one(self, j, x: torch.Tensor, steps: torch.Tensor, sent: torch.Tensor) -> torch.Tensor:
        """Step ``j`` (0-based) of the masked rollout: rows with ``steps > j`` move one step."""
        index = (steps - 1 - j).clamp(min=0).view(-1, 1, 1).expand(-1, 1, sent.shape[-1])
        action = sent.gather(1, index).squeeze(1)
        pred, _, _ = self.model.predict(x, action.to(x.dtype))
        return torch.where((steps > j).unsqueeze(-1), pred.to(x.dtype), x)

    def forward(self, base: torch.Tensor, steps: torch.Tensor, sent_actions: torch.Tensor) -> torch.Tensor:
        steps = steps.clamp(min=0, max=self.history)
        if torch.compiler.is_exporting():
            def cond(j, x):
                return j < steps.max()

            def body(j, x):
                return j + 1, self._one(j, x, steps, sent_actions)

            _, out = torch.while_loop(cond, body, (torch.zeros((), dtype=steps.dtype, device=steps.device), base))
            return out
        x = base
        count = self.history if torch.jit.is_tracing() else int(steps.max()) if steps.numel() else 0
        for j in range(count):
            x = self._one(j, x, steps, sent_actions)
        return x

    def extra_repr(self) -> str:
        return f"history={self.history}"
