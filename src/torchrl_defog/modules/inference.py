"""One action per env step from a DeFog policy, with a rolling per-sub-env context."""
from __future__ import annotations

from collections.abc import Mapping

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from tensordict.utils import NestedKey

from .actors import _ARGS, _DeFogActorBase
from .context import push_context, record_action

__all__ = ["DeFogInferenceWrapper"]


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

    Per call it reads the current step's entries from the env tensordict (observation,
    return-to-go, drop span, timestep: held values as the frame-drop env pipeline delivers them,
    raw, since normalisation lives in the model), appends them to a rolling context of each
    sub-env, runs the policy on ``[N, K]`` contexts and writes only the current action
    ``[*batch, action_dim]`` to ``out_action_key``. The context is built exactly as a training
    window (see the ``FrameDropSampler``):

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
      ``True``, so a batched env with episodes of different ages is handled per sub-env.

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
            ``drop_span``, ``timestep``, ``mask``).

    Keyword Args:
        context_len (int): K, the number of steps in the context (as in training).
        env_keys (dict, optional): env-side key per argument, where the current step's value is
            read; defaults to the policy's key, except ``timestep`` read from ``"step_count"``.
        out_action_key (NestedKey): where the current action is written. Defaults to ``"action"``.
        is_init_key (NestedKey): episode-start flag, used if present. Defaults to ``"is_init"``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_defog.modules import DeFogActor, DeFogInferenceWrapper, make_defog_policy
        >>> cfg = DeFogActor.default_config()
        >>> cfg.n_embd, cfg.n_layer, cfg.n_head, cfg.n_inner = 32, 1, 1, 64
        >>> policy = DeFogInferenceWrapper(make_defog_policy(DeFogActor(4, 2, cfg)), context_len=5)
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
    """

    def __init__(
        self,
        policy: TensorDictModuleBase,
        *,
        context_len: int,
        env_keys: Mapping[str, NestedKey] | None = None,
        out_action_key: NestedKey = "action",
        is_init_key: NestedKey = "is_init",
    ):
        super().__init__()
        if int(context_len) < 1:
            raise ValueError(f"context_len must be >= 1, got {context_len}.")
        self.policy = policy
        self.context_len = int(context_len)
        self.policy_keys, net, net_module = _find_net(policy)
        self._net = net
        self._fast = _fast_path(policy, net_module)
        self.active = None
        self.action_dim = net.transformer.action_dim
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
            if arg not in ("action", "mask")
        }
        self.env_keys.setdefault("timestep", env_keys.get("timestep", "step_count"))
        self.out_action_key = out_action_key
        self.is_init_key = is_init_key
        self.in_keys = list(self.env_keys.values())
        self.out_keys = [out_action_key]
        self.reset()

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
        (filled slots, ``[N, K]``) and ``"position"`` (slot of the current step, ``[N]``)."""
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
                f"DeFogInferenceWrapper needs the timestep {self.env_keys['timestep']!r} "
                f"(TorchRL's StepCounter) or {self.is_init_key!r} (InitTracker) in the env "
                f"tensordict to restart contexts at resets; keys present: {list(td.keys(True))}."
            )
        return start

    def _allocate(self, current: dict[str, torch.Tensor], n: int, device) -> None:
        K = self.context_len
        self._ctx = {
            arg: torch.zeros(n, K, *value.shape[1:], dtype=value.dtype, device=device)
            for arg, value in current.items()
        }
        self._ctx["action"] = torch.zeros(n, K, self.action_dim, device=device)
        self._age = torch.zeros(n, dtype=torch.long, device=device)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        batch_shape = tensordict.batch_size
        n = batch_shape.numel()
        current = {}
        for arg, key in self.env_keys.items():
            value = tensordict.get(key, None)
            if value is None:
                if arg == "timestep" and "timestep" not in self.policy_keys:
                    continue
                raise KeyError(
                    f"DeFogInferenceWrapper reads {arg} from key {key!r}, absent from the env "
                    f"tensordict (keys: {list(tensordict.keys(True))})."
                )
            current[arg] = value.reshape(n, *value.shape[len(batch_shape):])
        if "timestep" not in self.policy_keys:
            current.pop("timestep", None)
        start = self._episode_start(tensordict, n)
        device = current["observation"].device
        if self._ctx is None or self._age.shape[0] != n:
            self._allocate(current, n, device)
        # the context logic shared with DeFogController (torchrl_defog.modules.context)
        ctx, age, pos, mask = push_context(self._ctx, self._age, start, current)
        rows = torch.arange(n, device=device)
        policy_in = TensorDict(
            {self.policy_keys[arg]: value for arg, value in ctx.items()}, batch_size=[n, self.context_len]
        )
        if "mask" in self.policy_keys:
            policy_in.set(self.policy_keys["mask"], mask)
        action = self._act(policy_in, rows, pos, n)
        self._last = TensorDict({**ctx, "mask": mask, "position": pos}, batch_size=[n])
        ctx["action"] = record_action(ctx["action"], pos, action.detach())
        self._ctx, self._age = ctx, age
        tensordict.set(self.out_action_key, action.reshape(*batch_shape, *action.shape[1:]))
        return tensordict
