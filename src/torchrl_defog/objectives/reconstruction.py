"""Auxiliary next-state / next-return-to-go reconstruction loss (paper, Appendix C.1)."""
from __future__ import annotations

from dataclasses import dataclass

import torch  # noqa: F401  (used by the doctest examples)
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModule, dispatch
from tensordict.utils import NestedKey
from torchrl.objectives.common import LossModule
from torchrl.objectives.utils import distance_loss

from ..modules.actors import _DeFogActorBase

__all__ = ["ReconstructionLoss"]


class ReconstructionLoss(LossModule):
    """Regression of the DeFog auxiliary heads onto the true next state and return-to-go.

    The paper's Appendix C.1 ablation lets the model also predict the state and the
    return-to-go (off by default; its results are mixed). With an actor built with
    ``aux_heads=True`` (and wrapped by :func:`~torchrl_defog.modules.make_defog_policy`, which
    writes ``"state_pred"`` and ``"return_to_go_pred"``), this loss compares those predictions,
    read from the action token of step t, with the targets of step t normalised as the model
    normalises its inputs. The targets should be the true (undropped) values: by default
    ``("next", "observation")`` and ``("next", "return_to_go")``. Padded steps are excluded
    through :attr:`loss_mask_key` (``"auto"`` picks up ``("collector", "mask")``).

    Add it to :class:`~torchrl.objectives.DTLoss` / :class:`~torchrl.objectives.OnlineDTLoss`
    (both losses hold the same parameter objects as the actor). This costs a second forward pass
    of the actor per step, acceptable for an ablation.

    Args:
        actor_network (TensorDictModule): the DeFog policy with auxiliary heads.

    Keyword Args:
        state_coef (float): weight of the state term. Defaults to ``1.0``.
        return_coef (float): weight of the return-to-go term. Defaults to ``1.0``.
        loss_function (str): ``"l2"`` (default), ``"l1"`` or ``"smooth_l1"``.
        reduction (str): ``"mean"`` (default), ``"sum"`` or ``"none"``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_defog.modules import DeFogActor, make_defog_policy
        >>> from torchrl_defog.objectives import ReconstructionLoss
        >>> cfg = DeFogActor.default_config()
        >>> cfg.n_embd, cfg.n_layer, cfg.n_head, cfg.n_inner = 32, 1, 1, 64
        >>> policy = make_defog_policy(DeFogActor(4, 2, cfg, aux_heads=True))
        >>> td = TensorDict({"observation": torch.randn(8, 10, 4),
        ...     "action": torch.rand(8, 10, 2),
        ...     "return_to_go": torch.randn(8, 10, 1),
        ...     "drop_span": torch.zeros(8, 10, 1, dtype=torch.long),
        ...     "next": {"observation": torch.randn(8, 10, 4),
        ...              "return_to_go": torch.randn(8, 10, 1)},
        ...     }, [8, 10])
        >>> out = ReconstructionLoss(policy)(td)
        >>> sorted(out.keys())
        ['loss_return_to_go', 'loss_state']
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable tensordict keys (set with :meth:`set_keys`).

        Attributes:
            state_pred (NestedKey): predicted (normalised) next state. Defaults to ``"state_pred"``.
            return_to_go_pred (NestedKey): predicted (scaled) next return-to-go.
                Defaults to ``"return_to_go_pred"``.
            state_target (NestedKey): true next state, raw. Defaults to ``("next", "observation")``.
            return_to_go_target (NestedKey): true next return-to-go, raw.
                Defaults to ``("next", "return_to_go")``.
        """

        state_pred: NestedKey = "state_pred"
        return_to_go_pred: NestedKey = "return_to_go_pred"
        state_target: NestedKey = ("next", "observation")
        return_to_go_target: NestedKey = ("next", "return_to_go")

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys
    actor_network: TensorDictModule
    actor_network_params: TensorDictParams
    target_actor_network_params: TensorDictParams

    def __init__(
        self,
        actor_network: TensorDictModule,
        *,
        state_coef: float = 1.0,
        return_coef: float = 1.0,
        loss_function: str = "l2",
        reduction: str | None = None,
    ) -> None:
        super().__init__()
        nets = [m for m in actor_network.modules() if isinstance(m, _DeFogActorBase)]
        if not nets or not nets[0].aux_heads:
            raise ValueError(
                "ReconstructionLoss needs a DeFog actor built with aux_heads=True inside "
                "actor_network."
            )
        self.convert_to_functional(actor_network, "actor_network", create_target_params=False)
        self._model = [nets[0].transformer]  # list: not registered twice as a submodule
        self.state_coef = float(state_coef)
        self.return_coef = float(return_coef)
        self.loss_function = loss_function
        self.reduction = "mean" if reduction is None else reduction

    @property
    def in_keys(self):
        keys = set(self.actor_network.in_keys)
        keys.update((self.tensor_keys.state_target, self.tensor_keys.return_to_go_target))
        return sorted(keys, key=str)

    @property
    def out_keys(self):
        return ["loss_state", "loss_return_to_go"]

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Computes ``loss_state`` and ``loss_return_to_go``."""
        tensordict = tensordict.copy()
        model = self._model[0]
        keys = self.tensor_keys
        state_target = model.normalize_observation(tensordict.get(keys.state_target)).detach()
        rtg_target = model.normalize_return_to_go(tensordict.get(keys.return_to_go_target)).detach()
        with self.actor_network_params.to_module(self.actor_network, preserve_module_state=False):
            out = self.actor_network(tensordict)
        losses = {}
        for name, pred_key, target, coef in (
            ("loss_state", keys.state_pred, state_target, self.state_coef),
            ("loss_return_to_go", keys.return_to_go_pred, rtg_target, self.return_coef),
        ):
            loss = distance_loss(out.get(pred_key), target, loss_function=self.loss_function)
            losses[name] = coef * self._reduce_loss(loss, tensordict=tensordict)
        batch = tensordict.batch_size if self.reduction == "none" else []
        td_out = TensorDict(losses, batch_size=batch)
        self._clear_weakrefs(tensordict, td_out, "actor_network_params")
        return td_out
