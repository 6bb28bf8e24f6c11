"""One action per env step from a DeFog policy, with a rolling per-sub-env context (or from
TorchRL's stacked ``*_cat`` layout)."""
from __future__ import annotations

import warnings
from collections.abc import Mapping

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from tensordict.utils import NestedKey, unravel_key

from .actors import _ARGS, _DeFogActorBase
from .context import push_context, record_action

__all__ = ["DeFogInferenceWrapper"]

#: the names :meth:`DeFogInferenceWrapper.set_tensor_keys` takes (TorchRL's, plus the DeFog inputs)
_TENSOR_KEY_NAMES = ("observation", "action", "return_to_go", "drop_span", "timestep", "out_action")


def _context_size(inference_context: int | None, context_len: int | None) -> int:
    """K from ``inference_context`` or its deprecated alias ``context_len``."""
    if context_len is not None:
        warnings.warn(
            "DeFogInferenceWrapper(context_len=K) is deprecated: pass inference_context=K "
            "(TorchRL's DecisionTransformerInferenceWrapper name).",
            DeprecationWarning,
            stacklevel=3,
        )
        if inference_context is not None and int(inference_context) != int(context_len):
            raise ValueError(
                f"inference_context={inference_context} and its deprecated alias "
                f"context_len={context_len} disagree; pass inference_context only."
            )
        inference_context = context_len
    if inference_context is None:
        raise TypeError("DeFogInferenceWrapper needs inference_context=K (the context length of training).")
    if int(inference_context) < 1:
        raise ValueError(f"inference_context must be >= 1, got {inference_context}.")
    return int(inference_context)


def _fast_path(policy: TensorDictModuleBase, net_module: TensorDictModule):
    """``(net TensorDictModule, probabilistic module)`` when ``policy`` is exactly the
    actor-then-distribution sequence :func:`make_defog_policy` builds (then one action per step
    needs the net at the current slot only), else ``None``."""
    from tensordict.nn import ProbabilisticTensorDictModule, ProbabilisticTensorDictSequential

    if not isinstance(policy, ProbabilisticTensorDictSequential):
        return None
    modules = list(policy.module)
    if len(modules) != 2 or modules[0] is not net_module or not isinstance(modules[1], ProbabilisticTensorDictModule):
        return None
    prob = modules[1]
    if not set(prob.in_keys) <= set(net_module.out_keys):
        return None
    return net_module, prob


def _policy_arg_keys(policy: TensorDictModuleBase) -> tuple[dict[str, NestedKey], _DeFogActorBase]:
    """(forward-argument name -> tensordict key, actor) of the DeFog actor inside ``policy``."""
    return _find_net(policy)[:2]


def _find_net(policy: TensorDictModuleBase):
    for module in policy.modules():
        if isinstance(module, TensorDictModule) and isinstance(module.module, _DeFogActorBase):
            kwargs = module._kwargs or _ARGS[: len(module.in_keys)]
            return dict(zip(kwargs, module.in_keys)), module.module, module
    raise TypeError(
        "policy must contain a TensorDictModule around a DeFogActor / OnlineDeFogActor "
        f"(e.g. built by make_defog_policy), got {type(policy).__name__}."
    )


class DeFogInferenceWrapper(TensorDictModuleBase):
    """Runs a DeFog policy one env step at a time, keeping the last K steps of each sub-env.

    Per call it writes only the current action ``[*batch, action_dim]`` to ``out_action_key``.
    It reads the env tensordict in one of two layouts, told apart by the shape of the
    return-to-go entry:

    **Per-step layout** (``return_to_go`` is ``[*batch, 1]``: this package's pipeline). It reads
    the current step's entries (observation, return-to-go, drop span, timestep: held values as
    the frame-drop env pipeline delivers them, raw when normalisation lives in the model),
    appends them to a rolling context of each sub-env and runs the policy on ``[N, K]``
    contexts. The context is built exactly as a training window (see the ``FrameDropSampler``):

    - valid steps are left-aligned (slot 0 is the oldest kept step) and an episode younger than
      K fills slots ``0..age-1``: the unfilled slots lie after the current one, so the causal
      attention mask hides them, which is exactly what the attention mask of a right-padded
      training window does (no zero-filled old context as in
      :class:`~torchrl.modules.DecisionTransformerInferenceWrapper`);
    - the action slot of the current step is zero and unseen by its state token (the state token
      at t predicts a_t); after the call it is overwritten by the action returned, so past
      actions in the context are the ones actually taken;
    - a sub-env's context restarts when its timestep is 0 (TorchRL's ``StepCounter``
      ``"step_count"`` after a (partial) reset), or where ``"is_init"`` (``InitTracker``) is
      ``True``, so a batched env with episodes of different ages is handled per sub-env. An env
      with neither raises, saying which transform to add.

    **Stacked layout** (``return_to_go`` is ``[*batch, K', 1]``: TorchRL's dt script, whose env
    stacks the last K' steps with ``UnsqueezeTransform(-2)`` + ``CatFrames(N=K', dim=-2,
    padding="constant")`` into ``"observation_cat"``, ``"action_cat"`` (the previous actions:
    slot ``-1`` is ``a_{t-1}``), ``"return_to_go_cat"``, and here ``"drop_span_cat"``, every
    entry the policy reads stacked alike). The env keeps the context, so no episode-start
    signal is needed. The context is what TorchRL's ``DecisionTransformerInferenceWrapper``
    feeds the policy: the current step at slot ``K' - 1``, actions shifted by one slot (the
    current action slot zero), and the slots older than the last ``inference_context`` zeroed
    (observation, action, return-to-go **and drop span**; a policy reading ``mask`` gets the
    kept slots). With the DeFog actor (which reads the span of such blank slots as 0) both
    wrappers give the same actions (tested) for ``inference_context >= 2`` (at 1, TorchRL's
    slice ``[: -(1 - 1)]`` masks no action).

    The context is state of the wrapper (not of the tensordict), so one wrapper serves one
    batched env at a time; :meth:`reset` clears it, and a change of batch size re-allocates it.

    Speed: with a policy built by :func:`make_defog_policy` in eval mode, the net computes the
    current slot's state token only in its last block (``forward_at``) and the policy's own
    distribution module turns it into the action (same interaction type, same values up to
    float rounding). ``wrapper.active`` (bool ``[N]`` or ``None``) restricts the computation to
    those sub-envs (the others get zero actions; contexts are kept for all): the drop-rate sweep
    sets it to the episodes still being counted.

    Args:
        policy (TensorDictModuleBase): a DeFog policy, e.g. from
            :func:`~torchrl_defog.modules.make_defog_policy`; its in_keys tell which context
            entries it needs (``observation``, ``action``, ``return_to_go`` and optionally
            ``drop_span``, ``timestep``, ``mask``) and under which keys it reads them.

    Keyword Args:
        inference_context (int): K, the number of steps the policy sees (as in training). In
            the stacked layout, the number of most recent slots kept unmasked (TorchRL's
            meaning).
        context_len (int): deprecated alias of ``inference_context``.
        env_keys (dict, optional): env-side key per argument, where its value is read; defaults
            to the policy's key, except ``timestep`` read from ``"step_count"``. Also set by
            :meth:`set_tensor_keys`.
        out_action_key (NestedKey): where the current action is written. Defaults to ``"action"``.
        is_init_key (NestedKey): episode-start flag, used if present. Defaults to ``"is_init"``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_defog.modules import (DeFogActor, DeFogInferenceWrapper,
        ...                                    make_defog_policy)
        >>> cfg = DeFogActor.default_config()
        >>> cfg.n_embd, cfg.n_layer, cfg.n_head, cfg.n_inner = 32, 1, 1, 64
        >>> policy = DeFogInferenceWrapper(make_defog_policy(DeFogActor(4, 2, cfg)),
        ...                                inference_context=5)
        >>> for t in range(7):
        ...     td = TensorDict({"observation": torch.randn(3, 4),
        ...         "return_to_go": torch.full((3, 1), 100.0),
        ...         "drop_span": torch.zeros(3, 1, dtype=torch.long),
        ...         "step_count": torch.full((3, 1), t)}, [3])
        ...     td = policy(td)
        >>> td["action"].shape
        torch.Size([3, 2])
        >>> policy.context()["mask"].sum(-1)  # three sub-envs, all 5 slots filled
        tensor([5, 5, 5])

        TorchRL's stacked layout and names (a policy reading the ``*_cat`` entries, or
        :meth:`set_tensor_keys` naming them):

        >>> net = DeFogActor(4, 2, cfg, normalize=False)  # the TorchRL pipeline normalises
        >>> policy = make_defog_policy(net, observation_key="observation_cat",
        ...                            action_key="action_cat",
        ...     return_to_go_key="return_to_go_cat", drop_span_key="drop_span_cat")
        >>> wrapper = DeFogInferenceWrapper(policy, inference_context=3)
        >>> td = TensorDict({"observation_cat": torch.randn(2, 6, 4),
        ...                  "action_cat": torch.randn(2, 6, 2),
        ...     "return_to_go_cat": torch.rand(2, 6, 1),
        ...     "drop_span_cat": torch.ones(2, 6, 1, dtype=torch.long)}, [2])
        >>> wrapper(td)["action"].shape
        torch.Size([2, 2])
        >>> wrapper.context()["drop_span"].squeeze(-1)  # slots older than the last 3 masked
        tensor([[0, 0, 0, 1, 1, 1],
                [0, 0, 0, 1, 1, 1]])
    """

    def __init__(
        self,
        policy: TensorDictModuleBase,
        *,
        inference_context: int | None = None,
        context_len: int | None = None,
        env_keys: Mapping[str, NestedKey] | None = None,
        out_action_key: NestedKey = "action",
        is_init_key: NestedKey = "is_init",
    ):
        super().__init__()
        self.inference_context = _context_size(inference_context, context_len)
        self.policy = policy
        self.policy_keys, net, net_module = _find_net(policy)
        self._net = net
        self._fast = _fast_path(policy, net_module)
        self.active = None
        self.action_dim = net.transformer.action_dim
        frame_shape = getattr(net.transformer, "frame_shape", None)
        self._obs_event_dims = 1 if frame_shape is None else len(frame_shape)
        for arg in ("observation", "action", "return_to_go"):
            if arg not in self.policy_keys:
                raise ValueError(f"the policy reads no {arg!r} (its args: {list(self.policy_keys)}).")
        env_keys = dict(env_keys or {})
        unknown = set(env_keys) - set(_ARGS)
        if unknown:
            raise ValueError(f"env_keys has unknown arguments {sorted(unknown)}; choose in {_ARGS}.")
        self.env_keys = {
            arg: env_keys.get(arg, "step_count" if arg == "timestep" else key)
            for arg, key in self.policy_keys.items()
            if arg != "mask"
        }
        self.env_keys.setdefault("timestep", env_keys.get("timestep", "step_count"))
        self.out_action_key = out_action_key
        self.is_init_key = is_init_key
        self.out_keys = [out_action_key]
        self.reset()

    @property
    def context_len(self) -> int:
        """Deprecated name of ``inference_context`` (the context length K)."""
        return self.inference_context

    @property
    def in_keys(self) -> list:
        """The env keys read (the per-step layout's; the stacked layout also reads ``action``)."""
        return [key for arg, key in self.env_keys.items() if arg != "action"]

    def set_tensor_keys(self, **kwargs) -> None:
        """Sets the env-side keys, as :meth:`DecisionTransformerInferenceWrapper.set_tensor_keys
        <torchrl.modules.DecisionTransformerInferenceWrapper.set_tensor_keys>` does.

        Keyword Args:
            observation, action, return_to_go, drop_span, timestep (NestedKey, optional): where
                each input is read in the env tensordict (``action``: the stacked previous
                actions, read in the stacked layout only; ``timestep``: also the episode-start
                signal of the per-step layout). The policy keeps reading its own in_keys.
            out_action (NestedKey, optional): where the action is written; one of the policy's
                out_keys.

        Examples:
            >>> import torch
            >>> from torchrl_defog.modules import (DeFogActor, DeFogInferenceWrapper,
            ...                                    make_defog_policy)
            >>> cfg = DeFogActor.default_config()
            >>> cfg.n_embd, cfg.n_layer, cfg.n_head, cfg.n_inner = 32, 1, 1, 64
            >>> wrapper = DeFogInferenceWrapper(make_defog_policy(DeFogActor(4, 2, cfg)),
            ...                                 inference_context=5)
            >>> wrapper.set_tensor_keys(observation="observation_cat", action="action_cat",
            ...     return_to_go="return_to_go_cat", drop_span="drop_span_cat")
            >>> wrapper.in_keys
            ['observation_cat', 'return_to_go_cat', 'drop_span_cat', 'step_count']
        """
        unknown = set(kwargs) - set(_TENSOR_KEY_NAMES)
        if unknown:
            raise TypeError(f"set_tensor_keys got unknown name(s) {sorted(unknown)}; accepted: {list(_TENSOR_KEY_NAMES)}.")
        keys = {name: unravel_key(key) for name, key in kwargs.items()}
        out_action = keys.pop("out_action", None)
        for arg in keys:
            if arg not in self.env_keys:
                raise ValueError(f"the policy reads no {arg!r} (its args: {list(self.policy_keys)}).")
        if out_action is not None and out_action not in [unravel_key(k) for k in self.policy.out_keys]:
            raise ValueError(
                f"out_action={out_action!r} must be one of the policy's out_keys {self.policy.out_keys}."
            )
        self.env_keys.update(keys)
        if out_action is not None:
            self.out_action_key = out_action
            self.out_keys = [out_action]

    def _act(self, policy_in: TensorDict, rows: torch.Tensor, pos: torch.Tensor, n: int) -> torch.Tensor:
        active = self.active
        if active is not None:  # compute the sub-envs that still count only
            active = torch.as_tensor(active, dtype=torch.bool, device=rows.device).reshape(n)
            sel = active.nonzero().squeeze(-1)
            if sel.numel() == n:
                active = None
        td, p = (policy_in, pos) if active is None else (policy_in[sel], pos[sel])
        if self._fast is None or self._net.training:
            out = self.policy(td).get(self.out_action_key)
            picked = out[torch.arange(td.shape[0], device=rows.device), p]
        else:
            # the net for the current slot only, then the policy's own distribution module
            # (interaction type, bounds and spec as in the full policy)
            net_module, prob = self._fast
            args = {arg: td.get(key) for arg, key in self.policy_keys.items()}
            params = self._net.forward_at(**args, position=p)
            params = params if isinstance(params, tuple) else (params,)
            dist_in = TensorDict(dict(zip(net_module.out_keys, params)), batch_size=[td.shape[0]])
            picked = prob(dist_in).get(self.out_action_key)
        if active is None:
            return picked
        action = torch.zeros(n, *picked.shape[1:], dtype=picked.dtype, device=picked.device)
        return action.index_put((sel,), picked)

    def reset(self) -> None:
        """Forgets every sub-env's context."""
        self._ctx: dict[str, torch.Tensor] | None = None
        self._age: torch.Tensor | None = None
        self._last: TensorDict | None = None

    def context(self) -> TensorDict:
        """The inputs of the last call by argument name, ``[N, K, ...]``, with ``"mask"``
        (filled slots, ``[N, K]``; the kept slots in the stacked layout) and ``"position"``
        (slot of the current step, ``[N]``)."""
        if self._last is None:
            raise RuntimeError("no step has been run since the last reset.")
        return self._last

    def _episode_start(self, td: TensorDictBase, n: int) -> torch.Tensor:
        start = None
        timestep = td.get(self.env_keys["timestep"], None)
        if timestep is not None:
            start = timestep.reshape(n) == 0
        is_init = td.get(self.is_init_key, None)
        if is_init is not None:
            is_init = is_init.reshape(n)
            start = is_init if start is None else start | is_init
        if start is None:
            raise KeyError(
                f"DeFogInferenceWrapper cannot tell where episodes start: add InitTracker() (writes "
                f"{self.is_init_key!r}) or StepCounter() (writes {self.env_keys['timestep']!r}) to the env "
                f"transforms, e.g. env.append_transform(InitTracker())."
            )
        return start

    def _allocate(self, current: dict[str, torch.Tensor], n: int, device) -> None:
        K = self.inference_context
        self._ctx = {
            arg: torch.zeros(n, K, *value.shape[1:], dtype=value.dtype, device=device)
            for arg, value in current.items()
        }
        self._ctx["action"] = torch.zeros(n, K, self.action_dim, device=device)
        self._age = torch.zeros(n, dtype=torch.long, device=device)

    def _event_dims(self, arg: str) -> int:
        return self._obs_event_dims if arg == "observation" else 1

    def _read(self, tensordict: TensorDictBase, arg: str) -> torch.Tensor:
        key = self.env_keys[arg]
        value = tensordict.get(key, None)
        if value is None:
            raise KeyError(
                f"DeFogInferenceWrapper reads {arg} from key {key!r}, absent from the env "
                f"tensordict (keys: {list(tensordict.keys(True))}); name it with "
                f"set_tensor_keys({arg}=...)."
            )
        return value

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        batch_shape = tensordict.batch_size
        n = batch_shape.numel()
        rtg = self._read(tensordict, "return_to_go")
        if rtg.ndim == len(batch_shape) + 2:  # [*batch, K', 1]: TorchRL's CatFrames layout
            action = self._forward_stacked(tensordict, batch_shape, n)
        else:
            action = self._forward_per_step(tensordict, batch_shape, n)
        tensordict.set(self.out_action_key, action.reshape(*batch_shape, *action.shape[1:]))
        return tensordict

    def _forward_per_step(self, tensordict: TensorDictBase, batch_shape: torch.Size, n: int) -> torch.Tensor:
        current = {}
        for arg in self.env_keys:
            if arg == "action" or (arg == "timestep" and "timestep" not in self.policy_keys):
                continue
            value = self._read(tensordict, arg)
            if value.ndim != len(batch_shape) + self._event_dims(arg):
                raise ValueError(
                    f"{arg} ({self.env_keys[arg]!r}) has shape {tuple(value.shape)}, not one step "
                    f"[*batch, ...] of batch {tuple(batch_shape)} as return_to_go "
                    f"({self.env_keys['return_to_go']!r}): stack every input (TorchRL's CatFrames "
                    f"layout) or none."
                )
            current[arg] = value.reshape(n, *value.shape[len(batch_shape):])
        start = self._episode_start(tensordict, n)
        device = current["observation"].device
        if self._ctx is None or self._age.shape[0] != n:
            self._allocate(current, n, device)
        # the context logic shared with DeFogController (torchrl_defog.modules.context)
        ctx, age, pos, mask = push_context(self._ctx, self._age, start, current)
        rows = torch.arange(n, device=device)
        policy_in = TensorDict(
            {self.policy_keys[arg]: value for arg, value in ctx.items()}, batch_size=[n, self.inference_context]
        )
        if "mask" in self.policy_keys:
            policy_in.set(self.policy_keys["mask"], mask)
        action = self._act(policy_in, rows, pos, n)
        self._last = TensorDict({**ctx, "mask": mask, "position": pos}, batch_size=[n])
        ctx["action"] = record_action(ctx["action"], pos, action.detach())
        self._ctx, self._age = ctx, age
        return action

    def _forward_stacked(self, tensordict: TensorDictBase, batch_shape: torch.Size, n: int) -> torch.Tensor:
        nb = len(batch_shape)
        ctx, K = {}, None
        for arg in self.env_keys:
            if arg == "timestep" and "timestep" not in self.policy_keys:
                continue
            value = self._read(tensordict, arg)
            if value.ndim != nb + 1 + self._event_dims(arg) or (K is not None and value.shape[nb] != K):
                raise ValueError(
                    f"{arg} ({self.env_keys[arg]!r}) has shape {tuple(value.shape)}: the stacked "
                    f"layout (return_to_go {self.env_keys['return_to_go']!r} is [*batch, K', 1]) "
                    f"needs every input stacked alike, [*batch, {K or 'K'}, ...] (add it to the "
                    f"env's UnsqueezeTransform / CatFrames, e.g. as '{arg}_cat')."
                )
            K = value.shape[nb]
            ctx[arg] = value.reshape(n, *value.shape[nb:])
        device = ctx["observation"].device
        # as TorchRL's DecisionTransformerInferenceWrapper: the slots older than the last
        # inference_context are zeroed, the drop span included; actions move one slot left
        keep = torch.arange(K, device=device) >= K - self.inference_context
        action = ctx["action"]
        ctx["action"] = torch.cat([action[:, 1:], torch.zeros_like(action[:, :1])], dim=1)
        for arg in ("observation", "action", "return_to_go", "drop_span"):
            if arg in ctx:
                value = ctx[arg]
                ctx[arg] = torch.where(keep.view(1, K, *(1,) * (value.ndim - 2)), value, torch.zeros_like(value))
        mask = keep.expand(n, K)
        pos = torch.full((n,), K - 1, dtype=torch.long, device=device)
        policy_in = TensorDict({self.policy_keys[arg]: value for arg, value in ctx.items()}, batch_size=[n, K])
        if "mask" in self.policy_keys:
            policy_in.set(self.policy_keys["mask"], mask)
        action = self._act(policy_in, torch.arange(n, device=device), pos, n)
        self._last = TensorDict({**ctx, "mask": mask, "position": pos}, batch_size=[n])
        return action
