"""Cross-entropy Decision Transformer loss for discrete actions (the paper's Atari setting)."""
from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModule, dispatch
from tensordict.utils import NestedKey
from torch.nn import functional as F
from torchrl.objectives.common import LossModule

__all__ = ["DiscreteDTLoss"]


class DiscreteDTLoss(LossModule):
    """Cross-entropy between an actor's action logits and the dataset's discrete actions.

    TorchRL ships :class:`~torchrl.objectives.DTLoss` (regression) and
    :class:`~torchrl.objectives.OnlineDTLoss` (NLL of a continuous distribution) only; the
    DT / DeFog Atari setting trains a softmax over actions with cross-entropy. The actor writes
    raw logits ``[*batch, K, n_actions]`` (no ``tanh`` on them: it would cap the softmax); the
    target is an integer index ``[*batch, K]`` / ``[*batch, K, 1]`` or a one-hot
    ``[*batch, K, n_actions]``. Padded steps are excluded through :attr:`loss_mask_key`
    (``"auto"`` picks up ``("collector", "mask")``).

    Args:
        actor_network (TensorDictModule): module writing the logits.

    Keyword Args:
        label_smoothing (float): as in :func:`torch.nn.functional.cross_entropy`. Defaults to 0.
        reduction (str): ``"mean"`` (default), ``"sum"`` or ``"none"``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> from torchrl_defog.objectives import DiscreteDTLoss
        >>> actor = TensorDictModule(torch.nn.Linear(4, 6), in_keys=["observation"],
        ...                          out_keys=["logits"])
        >>> td = TensorDict({"observation": torch.randn(8, 10, 4),
        ...     "action": torch.randint(0, 6, (8, 10, 1))}, [8, 10])
        >>> DiscreteDTLoss(actor)(td)["loss"].shape
        torch.Size([])
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable tensordict keys (set with :meth:`set_keys`).

        Attributes:
            action_target (NestedKey): dataset action (index or one-hot). Defaults to ``"action"``.
            logits (NestedKey): actor output. Defaults to ``"logits"``.
        """

        action_target: NestedKey = "action"
        logits: NestedKey = "logits"

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys
    actor_network: TensorDictModule
    actor_network_params: TensorDictParams
    target_actor_network_params: TensorDictParams

    def __init__(
        self,
        actor_network: TensorDictModule,
        *,
        label_smoothing: float = 0.0,
        reduction: str | None = None,
    ) -> None:
        super().__init__()
        self.convert_to_functional(actor_network, "actor_network", create_target_params=False)
        self.label_smoothing = float(label_smoothing)
        self.reduction = "mean" if reduction is None else reduction

    @property
    def in_keys(self):
        return sorted({*self.actor_network.in_keys, self.tensor_keys.action_target}, key=str)

    @property
    def out_keys(self):
        return ["loss"]

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    def _target_index(self, target: torch.Tensor, logits: torch.Tensor) -> torch.Tensor:
        lead = logits.shape[:-1]
        if target.shape == logits.shape and (target.dtype.is_floating_point or target.dtype == torch.bool):
            return target.argmax(-1)
        if target.dtype.is_floating_point:
            raise TypeError(
                f"{self.tensor_keys.action_target!r}: a float target must be one-hot of shape "
                f"{tuple(logits.shape)}, got {tuple(target.shape)}."
            )
        if target.shape == (*lead, 1):
            target = target.squeeze(-1)
        if target.shape != lead:
            raise ValueError(
                f"{self.tensor_keys.action_target!r} must be an index of shape {tuple(lead)} or "
                f"{(*lead, 1)}, or one-hot {tuple(logits.shape)}; got {tuple(target.shape)}."
            )
        return target.long()

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Computes ``loss`` (cross-entropy)."""
        tensordict = tensordict.copy()
        target = tensordict.get(self.tensor_keys.action_target)
        with self.actor_network_params.to_module(self.actor_network, preserve_module_state=False):
            logits = self.actor_network(tensordict).get(self.tensor_keys.logits)
        index = self._target_index(target, logits)
        loss = F.cross_entropy(
            logits.flatten(0, -2), index.flatten(), reduction="none",
            label_smoothing=self.label_smoothing,
        ).reshape(index.shape)
        loss = self._reduce_loss(loss, tensordict=tensordict)
        td_out = TensorDict(loss=loss)
        self._clear_weakrefs(tensordict, td_out, "actor_network_params")
        return td_out
