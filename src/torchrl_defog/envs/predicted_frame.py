"""PredictedFrameTransform: a lost frame becomes a dynamics model's prediction instead of the held one."""
from __future__ import annotations

from typing import Optional

import torch
from tensordict import NestedKey, TensorDictBase, unravel_key
from torchrl.data import Composite, Unbounded
from torchrl.envs import Transform

from ..modules.dynamics import DynamicsModel
from ._frame_drop_placement import FrameDropPlacementError, earlier_transforms, register_placement_role

__all__ = ["PredictedFrameTransform"]

_ESTIMATE_KEY = "_predicted_frame_estimate"
_RTG_KEY = "_predicted_frame_return_to_go"


class PredictedFrameTransform(Transform):
    """Fills the frames a :class:`~torchrl_defog.envs.FrameDropTransform` drops with predictions.

    On a delivered step the observation passes through. On a lost step it becomes the rollout of
    ``model`` (a :class:`~torchrl_defog.modules.DynamicsModel`) from the last delivered frame
    through the actions sent since: the estimate of the previous step moved one step forward
    with the action just taken, so a run of ``k`` lost frames costs ``k`` one-step predictions,
    one per step. ``drop_span`` stays what the frame-drop transform wrote (how old the last real
    frame is), unless ``zero_span=True`` (the policy then takes the prediction for a delivered
    frame). The return-to-go stays the held one (the reward of a lost frame is lost with it),
    unless ``return_to_go_key`` is given and the model has a reward head: then it is the held
    value minus the predicted rewards since the last delivered frame.

    Place it right after the ``FrameDropTransform`` (which holds ``observation_key``), before any
    transform that normalises or stacks the observation (``ObservationNorm``,
    ``UnsqueezeTransform``, ``CatFrames``): the model works on the raw frames, and the derived
    entries must be built from the filled ones. Any other place raises
    ``FrameDropPlacementError`` (a ``ValueError``) when the chain is attached (or at the
    first reset). Its estimate lives in the env's state spec (``"_predicted_frame_estimate"``),
    so batched and partially reset envs keep one per sub-env.

    Args:
        model (DynamicsModel): the one-step model, e.g.
            ``DynamicsModel.from_checkpoint("runs/dynamics/dynamics.pt")`` (``defog dynamics``).

    Keyword Args:
        observation_key (NestedKey): the filled entry. Defaults to ``"observation"``.
        action_key (NestedKey): the action the policy sent. Defaults to ``"action"``.
        dropped_key (NestedKey): the frame-drop transform's dropped flag. Defaults to
            ``"frame_dropped"``.
        drop_span_key (NestedKey): the frame-drop transform's drop span. Defaults to ``"drop_span"``.
        zero_span (bool): write span 0 on predicted frames. Defaults to False.
        return_to_go_key (NestedKey, optional): predict the return-to-go of lost frames with the
            model's reward head (held by default).

    Examples:
        >>> import torch
        >>> from torchrl.envs import Compose, GymEnv, TransformedEnv
        >>> from torchrl_defog import FrameDropTransform
        >>> from torchrl_defog.envs import PredictedFrameTransform
        >>> from torchrl_defog.modules import DynamicsModel
        >>> _ = torch.manual_seed(0)
        >>> model = DynamicsModel(3, 1, hidden=16, depth=1)
        >>> env = TransformedEnv(GymEnv("Pendulum-v1"), Compose(
        ...     FrameDropTransform(0.5, seed=0), PredictedFrameTransform(model)))
        >>> data = env.rollout(20)
        >>> lost = data["next", "frame_dropped"].squeeze(-1)
        >>> # a lost frame is the model's step from the previous frame with the action taken
        >>> pred, _, _ = model.predict(data["observation"], data["action"])
        >>> bool(lost.any()), torch.allclose(data["next", "observation"][lost], pred[lost], atol=1e-5)
        (True, True)
    """

    def __init__(
        self,
        model: DynamicsModel,
        *,
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
        dropped_key: NestedKey = "frame_dropped",
        drop_span_key: NestedKey = "drop_span",
        zero_span: bool = False,
        return_to_go_key: Optional[NestedKey] = None,
    ):
        if not isinstance(model, DynamicsModel):
            raise TypeError(f"PredictedFrameTransform expects a DynamicsModel, got {type(model).__name__}")
        if return_to_go_key is not None and not model.predict_reward:
            raise ValueError(
                f"PredictedFrameTransform(return_to_go_key={return_to_go_key!r}) predicts the return-to-go "
                "with the model's reward head, but the model has none: train it with predict_reward=True "
                "(`defog dynamics --predict-reward`) or leave return_to_go_key=None to hold it"
            )
        self.observation_key = unravel_key(observation_key)
        self.return_to_go_key = None if return_to_go_key is None else unravel_key(return_to_go_key)
        keys = [self.observation_key] + ([self.return_to_go_key] if self.return_to_go_key is not None else [])
        super().__init__(in_keys=keys, out_keys=keys)
        self.model = model.eval()
        self.action_key, self.dropped_key = unravel_key(action_key), unravel_key(dropped_key)
        self.drop_span_key = unravel_key(drop_span_key)
        self.zero_span = bool(zero_span)
        self.__dict__["_placed"] = False

    # -- placement ------------------------------------------------------------------------------
    def set_container(self, container) -> None:
        super().set_container(container)
        self._check_placement()

    def _check_placement(self) -> None:
        from .frame_drop import FrameDropTransform

        before, attached = earlier_transforms(self)
        previous = before[-1] if before else None
        if isinstance(previous, FrameDropTransform) and self.observation_key in previous.in_keys:
            self.__dict__["_placed"] = attached
            return
        if previous is None and not attached:
            return  # not in a chain yet: checked when attached and at the first reset
        what = "nothing" if previous is None else f"{type(previous).__name__}"
        raise FrameDropPlacementError(
            f"PredictedFrameTransform(observation_key={self.observation_key!r}) must come right after a "
            f"FrameDropTransform that holds {self.observation_key!r}, but it comes after {what}: place it "
            "directly after FrameDropTransform, before ObservationNorm / UnsqueezeTransform / CatFrames"
        )

    # -- specs -------------------------------------------------------------------------------
    def _state_entries(self, observation_spec: Composite) -> dict:
        obs = observation_spec[self.observation_key]
        entries = {_ESTIMATE_KEY: Unbounded(shape=obs.shape, dtype=obs.dtype, device=obs.device)}
        if self.return_to_go_key is not None:
            rtg = observation_spec[self.return_to_go_key]
            entries[_RTG_KEY] = Unbounded(shape=rtg.shape, dtype=rtg.dtype, device=rtg.device)
        return entries

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        missing = [k for k in (self.observation_key, self.dropped_key, self.drop_span_key)
                   if k not in observation_spec.keys(True, True)]
        if missing:
            raise KeyError(f"PredictedFrameTransform: the env's observation spec lacks {missing} "
                           "(place it after a FrameDropTransform)")
        # the private estimate is an output too, so that step_mdp carries it to the next step
        for key, spec in self._state_entries(observation_spec).items():
            observation_spec[key] = spec
        return observation_spec

    def transform_input_spec(self, input_spec: Composite) -> Composite:
        entries = self._state_entries(self.parent.full_observation_spec)
        state_spec = input_spec["full_state_spec"]
        if state_spec is None:
            state_spec = Composite(shape=input_spec.shape, device=input_spec.device)
        for key, spec in entries.items():
            state_spec[key] = spec
        input_spec["full_state_spec"] = state_spec
        return input_spec

    # -- reset / step ----------------------------------------------------------------------------
    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        if not self.__dict__["_placed"]:
            self._check_placement()
        obs = tensordict_reset.get(self.observation_key)
        # a sub-env that is not reset and is inside a run of lost frames keeps its estimate;
        # every other one shows a delivered frame, which is its estimate
        old = tensordict.get(_ESTIMATE_KEY, None) if tensordict is not None else None
        dropped = tensordict_reset.get(self.dropped_key)
        estimate = obs if old is None else torch.where(_expand(dropped, obs), old, obs)
        tensordict_reset.set(_ESTIMATE_KEY, estimate)
        tensordict_reset.set(self.observation_key, estimate.clone())
        if self.return_to_go_key is not None:
            rtg = tensordict_reset.get(self.return_to_go_key)
            old_rtg = tensordict.get(_RTG_KEY, None) if tensordict is not None else None
            rtg = rtg if old_rtg is None else torch.where(_expand(dropped, rtg), old_rtg, rtg)
            tensordict_reset.set(_RTG_KEY, rtg)
            tensordict_reset.set(self.return_to_go_key, rtg.clone())
        if self.zero_span:
            tensordict_reset.set(self.drop_span_key, torch.zeros_like(tensordict_reset.get(self.drop_span_key)))
        return tensordict_reset

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        obs = next_tensordict.get(self.observation_key)
        dropped = next_tensordict.get(self.dropped_key)
        previous = tensordict.get(_ESTIMATE_KEY, None)
        if previous is None:
            raise KeyError(f"PredictedFrameTransform: the step input lacks {_ESTIMATE_KEY!r}; step from the "
                           "output of env.reset() (or step_mdp of a previous step)")
        rtg_key = self.return_to_go_key
        if bool(dropped.any()):
            with torch.no_grad():
                pred, _, reward = self.model.predict(previous, tensordict.get(self.action_key).to(previous.dtype))
            estimate = torch.where(_expand(dropped, obs), pred.to(obs.dtype), obs)
            if rtg_key is not None:
                held = next_tensordict.get(rtg_key)
                rtg = torch.where(_expand(dropped, held), tensordict.get(_RTG_KEY) - reward.to(held.dtype), held)
        else:
            estimate = obs
            rtg = next_tensordict.get(rtg_key) if rtg_key is not None else None
        next_tensordict.set(_ESTIMATE_KEY, estimate)
        next_tensordict.set(self.observation_key, estimate.clone())
        if rtg_key is not None:
            next_tensordict.set(_RTG_KEY, rtg)
            next_tensordict.set(rtg_key, rtg.clone())
        if self.zero_span:
            next_tensordict.set(self.drop_span_key, torch.zeros_like(next_tensordict.get(self.drop_span_key)))
        return next_tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        raise NotImplementedError(
            "PredictedFrameTransform is an env transform (it fills frames as the env steps); to fill the "
            "dropped frames of offline data use make_defog_buffer(..., placeholder='predicted', predictor=...)"
        )

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(model={self.model.extra_repr()}, observation_key={self.observation_key!r}, "
                f"zero_span={self.zero_span}, return_to_go_key={self.return_to_go_key!r})")


def _expand(flag: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    """``flag`` (``[*batch, 1]``) broadcast to ``like``'s shape."""
    flag = flag.reshape(like.shape[: flag.ndim - 1] + (1,) * (like.ndim - flag.ndim + 1))
    return flag.expand_as(like)


# a frame-drop process placed after the fill would drop the predicted frames: refused there too
register_placement_role(PredictedFrameTransform, "after_drop_process", required=True)
