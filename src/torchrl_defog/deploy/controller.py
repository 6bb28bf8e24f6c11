"""DeFogController: one action per control step from a DeFog checkpoint, torch tensors in and out.

No env, no TensorDict, no TorchRL in its interface: a robot-side loop calls
``ctrl.reset(observation, target_return)`` once per episode and ``ctrl.act(observation_or_None,
reward)`` at every control step. The whole step (held frame, return-to-go, drop span, K-step
context, the policy's deterministic action) is :class:`DeFogStep`, a plain ``nn.Module`` whose
state is a tuple of tensors: the same code runs eagerly here and in the file
``defog export`` writes (``torch.export`` of this module).
"""
from __future__ import annotations

import warnings
from pathlib import Path
from typing import Optional, Sequence, Union

import torch
from torch import nn

from .context import push_context, record_action
from .fill import PredictedFill, resolve_predictor

__all__ = ["DeFogController", "DeFogStep", "STATE_NAMES", "PREDICTOR_STATE_NAMES", "episode_actions"]

#: names of the state tensors of :class:`DeFogStep`, in order
STATE_NAMES = (
    "ctx_observation", "ctx_action", "ctx_return_to_go", "ctx_drop_span", "ctx_timestep", "fill",
    "held_observation", "held_return_to_go", "held_span", "timestep", "cum_reward", "target",
)
#: the state tensors a :class:`DeFogStep` with a predictor adds after :data:`STATE_NAMES`: the
#: last ``history`` actions sent (``[N, history, act_dim]``, newest first) and the estimate of
#: the current frame the policy was given (``[N, obs_dim]``)
PREDICTOR_STATE_NAMES = ("sent_actions", "estimate")


class DeFogStep(nn.Module):
    """One control step of a DeFog policy as a pure function of explicit state tensors.

    ``forward(observation, delivered, age, reward, start, target_return, frame_return, *state)
    -> (action, *new_state)`` for ``N`` robots (``state``: the tensors of ``step.state_names``):

    - ``observation`` (float ``[N, obs_dim]``): the newest frame that arrived (ignored where not
      ``delivered``); ``delivered`` (bool ``[N]``); ``age`` (int64 ``[N]``): how many steps old
      that frame is (0: on time);
    - ``reward`` (float ``[N]``): the true reward of the previous action (ignored at a start);
    - ``start`` (bool ``[N]``): the episode starts (its frame is always taken, age 0, and
      ``target_return`` (float ``[N]``) becomes the row's target);
    - ``frame_return`` (float ``[N]``): the true cumulative reward before the frame's step when
      the sender knows it (a robot that puts it in the frame's packet), else NaN (then it is
      taken from the rewards passed in).

    Semantics (those of :class:`~torchrl_defog.envs.FrameDropTransform`, with ages): a delivered
    frame of age ``a`` that is newer than the held one (``a <= held_span + 1``) becomes the held
    frame with drop span ``a`` and return-to-go ``target - (cumulative true reward up to step
    t - a)``; otherwise (lost, or older than what is held) the held frame and return-to-go repeat
    and the span grows by one. Rewards are true: the cumulative reward counts every reward
    passed in, and the return-to-go the model sees is the held one. The cumulative reward of the
    last ``history`` steps is kept, so ages up to ``history - 1`` (= ``max_drop_span``) get their
    exact return-to-go; an older frame gets the return-to-go of the oldest step kept and, in the
    model, the last row of the span table (which clamps spans the same way).

    The action is the policy's deterministic one (``TanhDelta``'s mode / ``TanhNormal``'s
    ``tanh(loc)``), rescaled to ``[low, high]``.

    With a ``predictor`` (:class:`~torchrl_defog.modules.DynamicsModel`) the policy is given the
    model's estimate of the current frame instead of the held one, as
    :class:`~torchrl_defog.envs.PredictedFrameTransform` does in an env: a frame of age ``a``
    that is taken is rolled forward through the ``a`` actions sent since it was taken
    (:class:`~torchrl_defog.deploy.fill.PredictedFill`), otherwise the previous estimate moves
    one step forward with the action just sent. The drop span and the return-to-go stay the held
    frame's (the span fed to the model is 0 with ``zero_span=True``). The state gains
    :data:`PREDICTOR_STATE_NAMES`: the last ``history`` actions sent, so ages up to ``history``
    are rolled exactly (an older frame is rolled through the ``history`` actions kept), and the
    estimate.

    Args:
        net: the ``DeFogActor`` / ``OnlineDeFogActor`` of a policy (put in eval mode).

    Keyword Args:
        context_len (int): K.
        drop_span (bool): feed the drop span (``False`` for a vanilla DT).
        timestep (bool): feed timesteps (the model has a timestep embedding).
        mask (bool): feed the filled-slot mask.
        low, high: action bounds of the policy's distribution.
        predictor (DynamicsModel or path, optional): fill lost and late frames with its rollouts.
        zero_span (bool): feed span 0 with a predicted frame (needs a predictor). Defaults to False.

    Examples:
        >>> import torch
        >>> from torchrl_defog.modules import DeFogActor, DynamicsModel
        >>> from torchrl_defog.deploy import DeFogStep
        >>> cfg = DeFogActor.default_config()
        >>> cfg.n_embd, cfg.n_layer, cfg.n_head, cfg.n_inner = 16, 1, 1, 32
        >>> step = DeFogStep(DeFogActor(4, 2, cfg, max_drop_span=8), context_len=3,
        ...                  predictor=DynamicsModel(4, 2, hidden=16, depth=1))
        >>> state = step.initial_state(1)
        >>> yes, no, nan = torch.ones(1, dtype=torch.bool), torch.zeros(1, dtype=torch.bool), torch.tensor([float("nan")])
        >>> out = step(torch.zeros(1, 4), yes, torch.zeros(1, dtype=torch.long), torch.zeros(1), yes,
        ...            torch.tensor([10.0]), nan, *state)           # step 0
        >>> action, state = out[0], out[1:]
        >>> out = step(torch.zeros(1, 4), no, torch.zeros(1, dtype=torch.long), torch.zeros(1), no,
        ...            torch.tensor([10.0]), nan, *state)           # step 1: lost, one step predicted
        >>> new = dict(zip(step.state_names, out[1:]))
        >>> pred, _, _ = step.predictor.model.predict(torch.zeros(1, 4), action)
        >>> len(step.state_names), torch.allclose(new["estimate"], pred), new["held_span"].tolist()
        (14, True, [1])
    """

    def __init__(self, net: nn.Module, *, context_len: int, drop_span: bool = True, timestep: bool = False,
                 mask: bool = False, low=-1.0, high=1.0, predictor=None, zero_span: bool = False):
        super().__init__()
        self.net = net.eval()
        model = net.transformer
        self.context_len = int(context_len)
        self.obs_dim = int(model.state_dim)
        self.act_dim = int(model.action_dim)
        self.max_drop_span = int(model.max_drop_span)
        self.history = self.max_drop_span + 1
        self.use_span, self.use_timestep, self.use_mask = bool(drop_span), bool(timestep), bool(mask)
        self.gaussian = type(net).__name__ == "OnlineDeFogActor"
        self.register_buffer("low", torch.as_tensor(low, dtype=torch.float32).expand(self.act_dim).clone())
        self.register_buffer("high", torch.as_tensor(high, dtype=torch.float32).expand(self.act_dim).clone())
        model = resolve_predictor(predictor)
        if zero_span and model is None:
            raise ValueError("zero_span=True feeds span 0 with a predicted frame; it needs a predictor "
                             "(a DynamicsModel or the path of its dynamics.pt)")
        self.predictor = None if model is None else PredictedFill(model, self.obs_dim, self.act_dim,
                                                                  history=self.history)
        self.zero_span = bool(zero_span)
        self.state_names = STATE_NAMES + (PREDICTOR_STATE_NAMES if self.predictor is not None else ())

    def initial_state(self, n: int, device=None) -> tuple[torch.Tensor, ...]:
        """Zero state for ``n`` robots (every row must ``start`` at its first step)."""
        K, D, A = self.context_len, self.obs_dim, self.act_dim
        f, i = dict(dtype=torch.float32, device=device), dict(dtype=torch.long, device=device)
        state = (
            torch.zeros(n, K, D, **f), torch.zeros(n, K, A, **f), torch.zeros(n, K, 1, **f),
            torch.zeros(n, K, 1, **i), torch.zeros(n, K, 1, **i), torch.zeros(n, **i),
            torch.zeros(n, D, **f), torch.zeros(n, 1, **f), torch.zeros(n, **i), torch.zeros(n, **i),
            torch.zeros(n, self.history, **f), torch.zeros(n, **f),
        )
        if self.predictor is not None:
            state += (torch.zeros(n, self.history, A, **f), torch.zeros(n, D, **f))
        return state

    def forward(self, observation, delivered, age, reward, start, target_return, frame_return, ctx_observation,
                ctx_action,
                ctx_return_to_go, ctx_drop_span, ctx_timestep, fill, held_observation, held_return_to_go,
                held_span, timestep, cum_reward, target, *predictor_state):
        zeros_l = torch.zeros_like(held_span)
        timestep = torch.where(start, zeros_l, timestep + 1)
        # cum_reward[:, a]: the true reward summed before step t - a
        now = torch.where(start, torch.zeros_like(reward), cum_reward[:, 0] + reward)
        cum_reward = torch.cat((now.unsqueeze(1), cum_reward[:, :-1]), dim=1)
        cum_reward = torch.where(start.unsqueeze(1), torch.zeros_like(cum_reward), cum_reward)
        target = torch.where(start, target_return.to(target.dtype), target)
        age = torch.where(start, zeros_l, age)
        take = start | (delivered & (age <= held_span + 1))
        at = age.clamp(max=self.history - 1).clamp(min=0).minimum(timestep)
        known = cum_reward.gather(1, at.unsqueeze(1)).squeeze(1)
        rtg = target - torch.where(torch.isfinite(frame_return) & ~start, frame_return.to(known.dtype), known)
        held_span = torch.where(take, age, held_span + 1)
        held_observation = torch.where(take.unsqueeze(1), observation.to(held_observation.dtype), held_observation)
        held_return_to_go = torch.where(take.unsqueeze(1), rtg.unsqueeze(1), held_return_to_go)
        shown = held_observation
        if self.predictor is not None:
            sent_actions, estimate = predictor_state
            # a taken frame rolls through the `age` actions sent since it was taken, anything
            # else is the previous estimate moved one step; a start shows its frame
            steps = torch.where(take, age.minimum(timestep), torch.ones_like(age))
            steps = torch.where(start, zeros_l, steps)
            base = torch.where(take.unsqueeze(1), held_observation, estimate)
            shown = estimate = self.predictor(base, steps, sent_actions)
        span_shown = zeros_l if self.zero_span else held_span
        buffers = {"observation": ctx_observation, "action": ctx_action, "return_to_go": ctx_return_to_go,
                   "drop_span": ctx_drop_span, "timestep": ctx_timestep}
        current = {"observation": shown, "return_to_go": held_return_to_go,
                   "drop_span": span_shown.unsqueeze(1), "timestep": timestep.unsqueeze(1)}
        ctx, fill, pos, mask = push_context(buffers, fill, start, current)
        params = self.net.forward_at(
            ctx["observation"], ctx["action"], ctx["return_to_go"],
            ctx["drop_span"] if self.use_span else None,
            ctx["timestep"] if self.use_timestep else None,
            mask if self.use_mask else None,
            position=pos,
        )
        x = params[0] if isinstance(params, tuple) else params
        lim = 1.0 - torch.finfo(torch.float32).resolution
        squashed = torch.tanh(x.float()).clamp(-lim, lim)
        action = self.low + (self.high - self.low) * (squashed + 1.0) / 2.0
        ctx_action = record_action(ctx["action"], pos, action)
        out = (action, ctx["observation"], ctx_action, ctx["return_to_go"], ctx["drop_span"], ctx["timestep"],
               fill, held_observation, held_return_to_go, held_span, timestep, cum_reward, target)
        if self.predictor is not None:
            kept = torch.where(start.view(-1, 1, 1), torch.zeros_like(sent_actions), sent_actions)[:, :-1]
            out += (torch.cat((action.unsqueeze(1).to(kept.dtype), kept), dim=1), estimate)
        return out


def _policy_parts(policy):
    """(net, reads drop span, reads timestep, reads mask, low, high) of a make_defog_policy policy."""
    from ..modules.inference import _fast_path, _find_net

    keys, net, net_module = _find_net(policy)
    fast = _fast_path(policy, net_module)
    if fast is None:
        raise TypeError("DeFogController needs a policy built by make_defog_policy (actor then distribution).")
    kw = getattr(fast[1], "distribution_kwargs", {}) or {}
    low, high = kw.get("low", -1.0), kw.get("high", 1.0)
    return net, "drop_span" in keys, "timestep" in keys, "mask" in keys, low, high


class _Streaming:
    """Input checks, single / batched handling and the step loop shared by
    :class:`DeFogController` (eager :class:`DeFogStep`) and
    :class:`~torchrl_defog.deploy.ExportedPolicy` (the exported file). Subclasses set
    ``obs_dim``, ``act_dim``, ``context_len``, ``max_drop_span``, ``device``, ``nonfinite`` and
    implement ``_initial_state(n)`` and ``_step(*inputs, *state)``."""

    def _init_streaming(self, nonfinite: str) -> None:
        if nonfinite not in ("drop", "raise"):
            raise ValueError(f"nonfinite must be 'drop' or 'raise', got {nonfinite!r}.")
        self.nonfinite = nonfinite
        self.nonfinite_frames = 0
        self.clamped_ages = 0
        self._state: Optional[tuple] = None
        self._single = False
        self._warned = False


    # -- input checks ---------------------------------------------------------------------------
    def _obs(self, observation, n: Optional[int]) -> torch.Tensor:
        obs = torch.as_tensor(observation, dtype=torch.float32, device=self.device)
        if n is None:  # reset: decides single / batched
            if obs.ndim == 1:
                obs = obs.unsqueeze(0)
            if obs.ndim != 2 or obs.shape[-1] != self.obs_dim:
                raise ValueError(f"observation must be [{self.obs_dim}] or [N, {self.obs_dim}] "
                                 f"(obs_dim={self.obs_dim}), got shape {tuple(obs.shape)}.")
            return obs
        expected = (self.obs_dim,) if self._single else (n, self.obs_dim)
        if tuple(obs.shape) != expected:
            raise ValueError(f"observation must have shape {list(expected)} (obs_dim={self.obs_dim}), "
                             f"got shape {tuple(obs.shape)}.")
        return obs.reshape(n, self.obs_dim)

    def _per_robot(self, name: str, value, n: int, dtype) -> torch.Tensor:
        t = torch.as_tensor(value, dtype=dtype, device=self.device)
        if t.ndim == 0:
            return t.expand(n).clone()
        if t.numel() != n or (t.ndim != 1 and not (self._single and t.numel() == 1)):
            raise ValueError(f"{name} must be a scalar or [N] = [{n}], got shape {tuple(t.shape)}.")
        return t.reshape(n)

    @property
    def num_robots(self) -> int:
        if self._state is None:
            raise RuntimeError("call reset(observation, target_return) first.")
        return self._state[5].shape[0]

    @property
    def drop_span(self) -> torch.Tensor:
        """int64 ``[N]``: the drop span (age of the held frame) of the last step."""
        return self._state[8].clone()

    @property
    def held_return_to_go(self) -> torch.Tensor:
        return self._state[7].squeeze(-1).clone()

    @property
    def estimate(self) -> torch.Tensor:
        """float ``[N, obs_dim]``: the observation the policy was given at the last step (the held
        frame, or with a predictor the model's estimate of the current frame)."""
        if self._state is None:
            raise RuntimeError("call reset(observation, target_return) first.")
        names = list(self.state_names)
        return self._state[names.index("estimate" if "estimate" in names else "held_observation")].clone()

    @property
    def state(self) -> tuple:
        """The state tensors (see ``STATE_NAMES``)."""
        return self._state

    # -- control ----------------------------------------------------------------------------------
    def reset(self, observation, target_return=None) -> torch.Tensor:
        """Starts an episode for every robot with its first (always delivered) frame; returns the
        action of step 0 (``[act_dim]`` or ``[N, act_dim]``)."""
        obs = self._obs(observation, None)
        self._single = torch.as_tensor(observation).ndim == 1
        n = obs.shape[0]
        if target_return is None:
            target_return = getattr(self, "target_return", None)
            if target_return is None:
                raise ValueError("target_return is required (the checkpoint's is used by from_checkpoint).")
        target = self._per_robot("target_return", target_return, n, torch.float32)
        if not bool(torch.isfinite(obs).all()) or not bool(torch.isfinite(target).all()):
            raise ValueError("the first frame and target_return must be finite (a reset frame cannot be dropped).")
        self._state = self._initial_state(n)
        start = torch.ones(n, dtype=torch.bool, device=self.device)
        with torch.no_grad():
            return self._run(obs, start, torch.zeros(n, dtype=torch.long, device=self.device),
                             torch.zeros(n, device=self.device), start, target, None)

    @torch.no_grad()
    def act(self, observation, reward=0.0, *, age=0, delivered=None, cumulative_reward=None) -> torch.Tensor:
        """The action for this control step (``[act_dim]`` or ``[N, act_dim]``).

        ``cumulative_reward`` (scalar or ``[N]``, optional): the true reward summed before the
        frame's step, when the frame carries it (a remote robot puts it in the packet); the
        frame's return-to-go is then ``target - cumulative_reward`` whatever rewards were passed."""
        if self._state is None:
            raise RuntimeError("call reset(observation, target_return) before act().")
        n = self._state[5].shape[0]
        if observation is None:
            obs = self._state[6]
            mask = torch.zeros(n, dtype=torch.bool, device=self.device)
        else:
            obs = self._obs(observation, n)
            mask = (torch.ones(n, dtype=torch.bool, device=self.device) if delivered is None
                    else self._per_robot("delivered", delivered, n, torch.bool))
        rew = self._per_robot("reward", reward, n, torch.float32)
        if not bool(torch.isfinite(rew).all()):
            raise ValueError(f"reward must be finite, got {rew.tolist()}.")
        ages = self._per_robot("age", age, n, torch.long)
        if bool((ages < 0).any()):
            raise ValueError(f"age must be >= 0 (steps since the frame was taken), got {ages.tolist()}.")
        t_next = self._state[9] + 1
        if bool((mask & (ages > t_next)).any()):
            raise ValueError(f"age {ages.tolist()} is older than the episode (step {t_next.tolist()}): "
                             "expected age <= steps since reset.")
        bad = mask & ~torch.isfinite(obs).all(-1)
        if bool(bad.any()):
            if self.nonfinite == "raise":
                raise ValueError(f"observation has NaN/inf values in rows {bad.nonzero().flatten().tolist()}.")
            self.nonfinite_frames += int(bad.sum())
            if not self._warned:
                warnings.warn("DeFogController: a frame with NaN/inf values is treated as lost.", stacklevel=2)
                self._warned = True
            mask = mask & ~bad
            obs = torch.where(bad.unsqueeze(-1), self._state[6], obs)
        self.clamped_ages += int((mask & (ages > self.max_drop_span)).sum())
        start = torch.zeros(n, dtype=torch.bool, device=self.device)
        frame_return = None
        if cumulative_reward is not None:
            frame_return = self._per_robot("cumulative_reward", cumulative_reward, n, torch.float32)
            if not bool(torch.isfinite(frame_return).all()):
                raise ValueError(f"cumulative_reward must be finite, got {frame_return.tolist()}.")
        return self._run(obs, mask, ages, rew, start, self._state[11], frame_return)

    def _run(self, obs, mask, ages, rew, start, target, frame_return=None) -> torch.Tensor:
        if frame_return is None:
            frame_return = torch.full((obs.shape[0],), float("nan"), device=self.device)
        out = self._step(obs, mask, ages, rew, start, target, frame_return, *self._state)
        action, self._state = out[0], tuple(out[1:])
        return action[0] if self._single else action


class DeFogController(_Streaming):
    """Streaming DeFog control: torch tensors in, actions out, the K-step context kept inside.

    One robot: ``reset(obs [obs_dim], target_return)``, then ``act(obs [obs_dim] or None, reward)``
    returns ``[act_dim]``. ``N`` robots: ``reset(obs [N, obs_dim], target)`` and ``act(obs
    [N, obs_dim], reward [N], delivered=mask [N])`` returns ``[N, act_dim]`` (rows where
    ``delivered`` is ``False`` are lost frames; their observation values are ignored).

    - ``None`` (or ``delivered=False``): the frame was lost; the controller repeats the held
      observation and return-to-go and the drop span grows, exactly as
      :class:`~torchrl_defog.envs.FrameDropTransform` does in an env (tested action for action
      against :class:`~torchrl_defog.modules.DeFogInferenceWrapper` in such an env).
    - ``age=a`` (int or int64 ``[N]``): the frame passed is ``a`` steps old (the newest that
      arrived); its drop span is ``a``, its return-to-go the one of step ``t - a``. A frame older
      than the one already held is ignored (as a lost one). See :class:`DeFogStep`.
    - ``reward``: the true reward of the previous action. Rewards are assumed to arrive at every
      step (they are the robot's own measurement; the frame is what the link loses): the
      cumulative reward stays true, the return-to-go the model sees is the held one.
    - ``predictor`` (a :class:`~torchrl_defog.modules.DynamicsModel` or the path of its
      ``dynamics.pt``, from ``defog dynamics``): the policy is given the model's estimate of the
      current frame instead of the held one, as :class:`~torchrl_defog.envs.PredictedFrameTransform`
      gives it in an env (tested action for action against it): a lost frame is the previous
      estimate moved one step forward with the action just sent, a frame ``a`` steps late is
      rolled forward through the ``a`` actions sent since it was taken. The drop span and the
      return-to-go stay the held frame's; ``zero_span=True`` feeds span 0 instead (as the
      transform's ``zero_span``). A predictor for other observation / action sizes than the
      policy's raises ``ValueError`` naming both. :attr:`estimate` is what the policy was given.

    Bad input: a wrong observation size, a negative age, an age above the elapsed steps or a
    reward of the wrong shape raise ``ValueError`` naming the value and what was expected. A
    frame with NaN/inf is, by default (``nonfinite="drop"``), treated as lost (counted in
    ``nonfinite_frames``, one warning); ``nonfinite="raise"`` raises instead. An age above
    ``max_drop_span`` is accepted: the span is clamped to the table's last row, as the model does
    for long blackouts, and the return-to-go is the one ``max_drop_span`` steps back (counted in
    ``clamped_ages``). ``act`` before ``reset`` raises ``RuntimeError``.

    Examples:
        >>> import torch
        >>> from torchrl_defog.modules import DeFogActor, make_defog_policy
        >>> from torchrl_defog.deploy import DeFogController
        >>> cfg = DeFogActor.default_config()
        >>> cfg.n_embd, cfg.n_layer, cfg.n_head, cfg.n_inner = 32, 1, 1, 64
        >>> ctrl = DeFogController(make_defog_policy(DeFogActor(4, 2, cfg, max_drop_span=20)),
        ...                        context_len=5)
        >>> a = ctrl.reset(torch.zeros(4), target_return=100.0)  # step 0's action
        >>> a = ctrl.act(torch.randn(4), reward=1.0)
        >>> a = ctrl.act(None, reward=1.0)          # lost frame: span 1
        >>> a = ctrl.act(torch.randn(4), 0.5, age=1)  # a late frame: one step old
        >>> a.shape, ctrl.drop_span.tolist()
        (torch.Size([2]), [1])

        With a dynamics model, the frame 2 steps late is rolled forward through the 2 actions
        sent since it was taken:

        >>> from torchrl_defog.modules import DynamicsModel
        >>> model = DynamicsModel(4, 2, hidden=32, depth=2)
        >>> ctrl = DeFogController(make_defog_policy(DeFogActor(4, 2, cfg, max_drop_span=20)), context_len=5,
        ...                        predictor=model)
        >>> frames = torch.randn(2, 4)
        >>> a0 = ctrl.reset(frames[0], target_return=100.0)                 # step 0
        >>> a1, a2 = ctrl.act(None, reward=1.0), ctrl.act(None, reward=1.0)  # steps 1, 2: lost
        >>> a3 = ctrl.act(frames[1], reward=1.0, age=2)   # step 3: the frame of step 1 arrives
        >>> ref = model.rollout(frames[1], torch.stack([a1, a2]))[-1]
        >>> torch.allclose(ctrl.estimate, ref), ctrl.drop_span.tolist()
        (True, [2])
    """

    def __init__(self, policy, *, context_len: int, device: Union[str, torch.device, None] = None,
                 nonfinite: str = "drop", env: Optional[str] = None, method: Optional[str] = None,
                 predictor=None, zero_span: bool = False):
        self._init_streaming(nonfinite)
        net, span, ts, mask, low, high = _policy_parts(policy)
        self.device = torch.device(device) if device is not None else next(net.parameters()).device
        self.step_module = DeFogStep(net, context_len=context_len, drop_span=span, timestep=ts, mask=mask,
                                     low=low, high=high, predictor=predictor,
                                     zero_span=zero_span).to(self.device).eval()
        self.state_names = self.step_module.state_names
        self.obs_dim, self.act_dim = self.step_module.obs_dim, self.step_module.act_dim
        self.context_len, self.max_drop_span = self.step_module.context_len, self.step_module.max_drop_span
        self.env, self.method = env, method

    def _initial_state(self, n: int) -> tuple:
        return self.step_module.initial_state(n, self.device)

    def _step(self, *args):
        return self.step_module(*args)

    @classmethod
    def from_checkpoint(cls, path: Union[str, Path], *, device=None, env: Optional[str] = None,
                        obs_dim: Optional[int] = None, **kwargs) -> "DeFogController":
        """A controller for the policy in a training checkpoint (``final.pt``, ``main.pt``, ...),
        loaded with :func:`~torchrl_defog.trainers.checkpoint.load_checkpoint` (weights only).
        ``env`` / ``obs_dim``, if given, must match the checkpoint's (else ``ValueError`` naming
        both: a checkpoint trained for another env)."""
        from ..configs import METHODS
        from ..trainers.recipe import load_agent

        agent = load_agent(path)
        cfg = agent.cfg
        if not METHODS.get(cfg.method).keeps_context:
            raise ValueError(f"{path}: method {cfg.method!r} keeps no context; DeFogController runs "
                             "DeFog / DT checkpoints.")
        if env is not None and str(env).lower() != str(cfg.env).lower():
            raise ValueError(f"{path} is a checkpoint for env {cfg.env!r}, expected {env!r}.")
        if obs_dim is not None and int(obs_dim) != int(agent.stats.obs_dim):
            raise ValueError(f"{path} expects observations of size {int(agent.stats.obs_dim)} "
                             f"(env {cfg.env!r}), got obs_dim={obs_dim}.")
        ctrl = cls(agent.policy, context_len=cfg.context_len, device=device, env=cfg.env, method=cfg.method,
                   **kwargs)
        ctrl.target_return = float(cfg.target_return)
        return ctrl

def episode_actions(ctrl: DeFogController, observations: torch.Tensor, rewards: torch.Tensor,
                    delivered: torch.Tensor, target_return: float, ages: Optional[Sequence[int]] = None
                    ) -> torch.Tensor:
    """Replays one recorded episode (``observations [T, D]``, ``rewards [T]``: the reward
    received before step t, ``delivered [T]``) through ``ctrl``; returns the actions ``[T, A]``."""
    T = observations.shape[0]
    out = [ctrl.reset(observations[0], target_return)]
    for t in range(1, T):
        a = 0 if ages is None else int(ages[t])
        out.append(ctrl.act(observations[t] if bool(delivered[t]) else None, float(rewards[t]), age=a))
    return torch.stack(out)
