"""FrameDropTransform: the Random Dropping MDP of the paper (section 3.1) as a TorchRL transform."""
from __future__ import annotations

import operator
import secrets
from collections.abc import Sequence
from typing import Optional, Union

import torch
from tensordict import NestedKey, TensorDictBase, unravel_key
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase, Transform, TransformedEnv
from torchrl.envs.transforms import Compose

from ..drop import DropProcess, as_drop_process, check_rate, counter_uniform, splitmix64_int

__all__ = ["FrameDropTransform"]

_MASK64 = (1 << 64) - 1
# batches up to this size draw in plain Python (identical values, far less per-step overhead)
_PY_DRAW_MAX = 8
# per-episode draw counters start at episode_index << 32 (default streams)
_EPISODE_SHIFT = 32
_INV_2_24 = 1.0 / (1 << 24)


def _to_float32(p: float) -> float:
    # drop probabilities are compared in float32 on the tensor path; do the same in Python
    return float(torch.tensor(p, dtype=torch.float32))


def _flat_key(key: NestedKey) -> str:
    return key if isinstance(key, str) else ".".join(key)


class FrameDropTransform(Transform):
    """Randomly drops observation frames, as the Random Dropping MDP of DeFog (ICLR 2023).

    After every step a drop draw decides whether the new frame is delivered. When it is dropped,
    every entry of ``in_keys`` repeats its last delivered value; when it is delivered, the entries
    take their new values. The frame returned by ``reset`` is always delivered. Two entries are
    added to the observations:

    - ``drop_span_key`` (int64, ``[*batch, 1]``): steps since the last delivered frame (0 when
      the frame is delivered), the ``k_t`` that DeFog embeds;
    - ``dropped_key`` (bool, ``[*batch, 1]``): whether the frame of this step was dropped.

    Only the entries of ``in_keys`` are held: the true ``reward`` (and ``done``) are untouched, so
    returns stay true returns.

    Args:
        drop_rate (float or sequence of floats): probability that a frame is dropped (Bernoulli
            drops, the paper's default). A sequence / tensor gives one rate per sub-env of a
            batched env (its length must equal the number of sub-envs), e.g. to evaluate all
            test drop rates in one batched env. Ignored when ``process`` is given.

    Keyword Args:
        in_keys (sequence of NestedKey): entries held while frames are dropped. Defaults to
            ``("observation",)``. Add ``"return_to_go"`` (placed after a ``TargetReturn``) to get
            the paper's return-to-go semantics, see below. A key missing from the env's specs
            raises a ``KeyError`` when the transform is attached.
        process (DropProcess or sequence of DropProcess, optional): drop process instead of a
            rate, e.g. :class:`~torchrl_defog.BernoulliDrop` or
            :class:`~torchrl_defog.MarkovDrop` (bursts of drops, Appendix C.2); a sequence
            gives one process per sub-env.
        drop_span_key (NestedKey): where the drop span is written. Defaults to ``"drop_span"``.
        dropped_key (NestedKey): where the dropped flag is written. Defaults to
            ``"frame_dropped"``.
        max_drop_span (int, optional): clamps the *reported* drop span to this value (the
            hold itself is unaffected). A model embeds the span with a finite table
            (``nn.Embedding(max_drop_span + 1, h)``); an unbounded span would index past it.
        seed (int, optional): seed of the drop streams. ``None`` draws one from OS entropy (not
            from torch). ``env.set_seed(s)`` re-seeds the streams with ``s``.
        stream_ids (sequence of int, optional): one drop-stream id per sub-env (see "Random
            streams"). Defaults to the sub-env's flat batch index.

    Random streams:
        Draws never use the global torch RNG. The draw of step ``c`` of sub-env ``i`` is
        ``counter_uniform(seed, stream_i, c)`` (:func:`torchrl_defog.drop.counter_uniform`), a
        pure function of its arguments, so a sub-env's drops do not depend on how many envs are
        batched together or in which order. ``c`` is a per-sub-env draw counter kept in the env
        state (next to the held values, the drop span and the previous dropped flag, all
        registered in the state spec like :class:`~torchrl.envs.TargetReturn` does, so they
        survive ``step_mdp`` and batched envs).

        - Default streams (``stream_ids=None``): ``stream_i`` is the flat batch index and the
          counter of the ``e``-th episode of sub-env ``i`` (counted since construction or the
          last ``env.set_seed``) starts at ``e << 32``, so successive episodes differ.
        - Explicit ``stream_ids``: the counter restarts at 0 on every reset, so an episode's
          drop pattern is a pure function of ``(seed, stream id, step)``: the same whether it
          runs alone or inside a large batch. Give every episode its own id (assign
          ``transform.stream_ids`` between batches of episodes).

        ``env.set_seed(s)`` (which TorchRL does not forward to transforms; this transform hooks
        the ``TransformedEnv`` it is attached to) re-seeds the streams and the episode count.
        Within :class:`~torchrl.envs.ParallelEnv` / :class:`~torchrl.envs.SerialEnv` each
        worker holds its own copy and receives its own seed, so workers draw different streams.

    Return-to-go:
        The return-to-go an agent sees under frame dropping is the one of the last delivered
        frame: target minus the cumulative true reward up to that frame. Compose a
        ``TargetReturn(target, out_keys=["return_to_go"], mode="reduce")`` *before* this
        transform and list ``"return_to_go"`` in ``in_keys``. ``TargetReturn`` computes the next
        value from the current one, so the held (stale) value must not feed it: for every held
        entry that the env below reads as a step input (its state spec, as ``return_to_go``
        here), this transform keeps the true latest value in the state (under a private
        ``"_frame_drop_true_<key>"`` entry) and restores it before the inner step. Everything
        before it in the chain (and the base env) sees true values; only what comes after (the
        policy) sees held ones. The true ``reward`` is never modified.

    Performance:
        Batches of up to 8 sub-envs on CPU draw in plain Python (same values as
        ``counter_uniform``), larger or accelerator batches with vectorised tensor ops; either way
        no per-step spec lookup or device sync. The held entries themselves are registered in
        the state spec, so a :class:`~torchrl.envs.ParallelEnv` with the transform inside its
        workers copies them to the workers at each step (one extra copy of the observation).

    Examples:
        >>> import torch
        >>> from torchrl.envs import Compose, GymEnv, TargetReturn, TransformedEnv
        >>> from torchrl_defog import FrameDropTransform
        >>> env = TransformedEnv(
        ...     GymEnv("Hopper-v5"),
        ...     Compose(
        ...         TargetReturn(3600.0, out_keys=["return_to_go"], mode="reduce"),
        ...         FrameDropTransform(0.5, in_keys=["observation", "return_to_go"]),
        ...     ),
        ... )
        >>> _ = env.set_seed(0)
        >>> data = env.rollout(10, break_when_any_done=False)
        >>> data["next", "drop_span"].dtype, data["next", "frame_dropped"].shape
        (torch.int64, torch.Size([10, 1]))
        >>> # a dropped frame repeats the previous observation ...
        >>> obs, nxt = data["observation"], data["next", "observation"]
        >>> dropped = data["next", "frame_dropped"].squeeze(-1)
        >>> bool((nxt[dropped] == obs[dropped]).all())
        True
        >>> # ... and the return-to-go is target minus the true reward up to the last delivered frame
        >>> reward = data["next", "reward"].squeeze(-1)
        >>> true_rtg = torch.cat([torch.tensor([3600.0]), 3600.0 - reward.cumsum(0)])  # frames 0..10
        >>> last_delivered = torch.arange(1, 11) - data["next", "drop_span"].squeeze(-1)
        >>> torch.allclose(data["next", "return_to_go"].squeeze(-1), true_rtg[last_delivered])
        True
    """

    def __init__(
        self,
        drop_rate: Union[float, Sequence[float], torch.Tensor] = 0.5,
        *,
        in_keys: Sequence[NestedKey] = ("observation",),
        process: Union[None, DropProcess, Sequence[DropProcess]] = None,
        drop_span_key: NestedKey = "drop_span",
        dropped_key: NestedKey = "frame_dropped",
        max_drop_span: Optional[int] = None,
        seed: Optional[int] = None,
        stream_ids: Optional[Sequence[int]] = None,
    ):
        if isinstance(in_keys, (str, tuple)):
            in_keys = [in_keys]
        in_keys = [unravel_key(k) for k in in_keys]
        if not in_keys:
            raise ValueError("in_keys must name at least one entry to hold, got an empty sequence")
        super().__init__(in_keys=in_keys, out_keys=in_keys)
        self.drop_span_key = unravel_key(drop_span_key)
        self.dropped_key = unravel_key(dropped_key)
        if max_drop_span is not None:
            if isinstance(max_drop_span, bool) or int(max_drop_span) != max_drop_span or max_drop_span < 1:
                raise ValueError(f"max_drop_span must be a positive integer or None, got {max_drop_span!r}")
            max_drop_span = int(max_drop_span)
        self.max_drop_span = max_drop_span
        self.processes = self._resolve_processes(drop_rate, process)
        self._rate_arg = "drop_rate" if process is None else "process"
        self._p_kd = [_to_float32(float(p.drop_probability(torch.zeros((), dtype=torch.bool)))) for p in self.processes]
        self._p_dd = [_to_float32(float(p.drop_probability(torch.ones((), dtype=torch.bool)))) for p in self.processes]
        self.__dict__["_pairs"] = None
        self._counter_key = "_frame_drop_counter"
        self._batch_shape: Optional[torch.Size] = None
        self.stream_ids = stream_ids
        self.reseed(secrets.randbits(62) if seed is None else seed)

    # -- configuration --------------------------------------------------------------------
    @staticmethod
    def _resolve_processes(drop_rate, process) -> list:
        if process is not None:
            if isinstance(process, DropProcess):
                return [process]
            if isinstance(process, Sequence) and not isinstance(process, str):
                procs = [as_drop_process(None, p) for p in process]
                if not procs:
                    raise ValueError("process must be a DropProcess or a non-empty sequence of them, got []")
                return procs
            return [as_drop_process(None, process)]  # raises a TypeError naming the type
        if isinstance(drop_rate, torch.Tensor):
            if drop_rate.ndim > 1:
                raise ValueError(
                    f"drop_rate must be a number or a 1-D sequence (one rate per sub-env), "
                    f"got a tensor of shape {tuple(drop_rate.shape)}"
                )
            drop_rate = drop_rate.reshape(-1).tolist() if drop_rate.ndim == 1 else drop_rate.item()
        if isinstance(drop_rate, Sequence) and not isinstance(drop_rate, str):
            if len(drop_rate) == 0:
                raise ValueError("drop_rate must be a number or a non-empty sequence, got []")
            return [as_drop_process(check_rate(r, f"drop_rate[{i}]")) for i, r in enumerate(drop_rate)]
        return [as_drop_process(drop_rate)]

    @property
    def stream_ids(self) -> Optional[list]:
        """Explicit drop-stream ids (one per sub-env), or ``None`` for the batch-index default."""
        return self._stream_ids

    @stream_ids.setter
    def stream_ids(self, value) -> None:
        if value is not None:
            if isinstance(value, torch.Tensor):
                value = value.reshape(-1).tolist()
            elif isinstance(value, int):
                value = [value]
            try:
                value = [operator.index(v) for v in value]
            except TypeError:
                raise TypeError(f"stream_ids must be None or a sequence of ints, got {value!r}") from None
            if not value:
                raise ValueError("stream_ids must be None or a non-empty sequence of ints, got []")
            shape = self.__dict__.get("_batch_shape")
            if shape is not None:
                self._check_numel("stream_ids", len(value), shape, allow_one=False)
        self._stream_ids = value
        self.__dict__["_cache"] = {}

    def reseed(self, seed: int) -> None:
        """Re-seed the drop streams and restart the episode count (``env.set_seed`` calls it)."""
        try:
            if isinstance(seed, bool):
                raise TypeError
            seed = operator.index(seed.item() if isinstance(seed, torch.Tensor) else seed)
        except (TypeError, ValueError, RuntimeError):
            raise TypeError(f"seed must be an int, got {seed!r}") from None
        self.seed = int(seed)
        s = self.seed & _MASK64
        self._seed_signed = s - (1 << 64) if s >= (1 << 63) else s  # counter_uniform takes int64
        self._episode_index = None  # per sub-env, allocated with the batch shape
        self._cache = {}

    @staticmethod
    def _check_numel(name: str, n: int, batch_shape: torch.Size, allow_one: bool = True) -> None:
        numel = batch_shape.numel()
        if n != numel and not (allow_one and n == 1):
            expected = "one value or one per sub-env" if allow_one else "one per sub-env (sub-envs sharing a stream would drop together)"
            raise ValueError(
                f"{name} has {n} entries but the env has batch_size {tuple(batch_shape)} "
                f"({numel} sub-envs): give {expected}"
            )

    def _set_batch_shape(self, batch_shape: torch.Size) -> None:
        if self._batch_shape == batch_shape:
            return
        self._check_numel(self._rate_arg, len(self.processes), batch_shape)
        if self._stream_ids is not None:
            self._check_numel("stream_ids", len(self._stream_ids), batch_shape, allow_one=False)
        self._batch_shape = batch_shape
        self._episode_index = None
        self._cache = {}

    def _tables(self, device: torch.device) -> dict:
        """Per-sub-env constants (Python lists and tensors), built once per device."""
        tables = self._cache.get(device)
        if tables is None:
            shape = self._batch_shape
            n = shape.numel()
            p_kd = self._p_kd * n if len(self._p_kd) == 1 else list(self._p_kd)
            p_dd = self._p_dd * n if len(self._p_dd) == 1 else list(self._p_dd)
            streams = list(range(n)) if self._stream_ids is None else list(self._stream_ids)
            tshape = (*shape, 1)
            seed_hash = splitmix64_int(self.seed & _MASK64)
            tables = {
                "n": n,
                "python": n <= _PY_DRAW_MAX and device.type == "cpu",
                "p_kd": p_kd,
                "p_dd": p_dd,
                "stream_hash": [splitmix64_int(seed_hash ^ (s & _MASK64)) for s in streams],
                "t_p_kd": torch.tensor(p_kd, dtype=torch.float32, device=device).view(tshape),
                "t_p_dd": torch.tensor(p_dd, dtype=torch.float32, device=device).view(tshape),
                "t_streams": torch.tensor(streams, dtype=torch.int64, device=device).view(tshape),
            }
            self._cache[device] = tables
        return tables

    # -- specs ------------------------------------------------------------------------------
    def _layout(self) -> list:
        """``[(key, true_key or None)]``: a private true copy is kept for the held entries that
        the env below this transform reads as step inputs (its state spec, e.g. the
        ``return_to_go`` of a ``TargetReturn``), so that they can be restored before its step."""
        pairs = self.__dict__.get("_pairs")
        if pairs is None:
            parent = self.parent
            state_spec = parent.full_state_spec if parent is not None else None
            inputs = set(state_spec.keys(True, True)) if state_spec is not None else set()
            pairs = [(key, ("_frame_drop_true_" + _flat_key(key)) if key in inputs else None) for key in self.in_keys]
            self.__dict__["_pairs"] = pairs
        return pairs

    def empty_cache(self) -> None:
        self.__dict__["_pairs"] = None
        super().empty_cache()

    def _new_specs(self, observation_spec: Composite) -> tuple:
        """Specs of the entries this transform adds: (observation entries, state entries)."""
        shape = observation_spec.shape
        device = observation_spec.device
        self._set_batch_shape(torch.Size(shape))
        self._check_in_keys(observation_spec)
        scalar = (*shape, 1)
        if self.max_drop_span is None:
            span_spec = Unbounded(shape=scalar, dtype=torch.int64, device=device)
        else:
            span_spec = Bounded(0, self.max_drop_span, shape=scalar, dtype=torch.int64, device=device)
        added = {
            self.drop_span_key: span_spec,
            self.dropped_key: Categorical(2, shape=scalar, dtype=torch.bool, device=device),
            self._counter_key: Unbounded(shape=scalar, dtype=torch.int64, device=device),
        }
        for key, true_key in self._layout():
            if true_key is not None:
                added[true_key] = observation_spec[key].clone()
        # the held values (the in_keys themselves) and the added entries are step inputs too,
        # so that step_mdp and batched envs carry them (as TargetReturn does)
        state = dict(added)
        for key in self.in_keys:
            state[key] = observation_spec[key].clone()
        return added, state

    def _check_in_keys(self, observation_spec: Composite) -> None:
        available = list(observation_spec.keys(True, True))
        for key in self.in_keys:
            if key not in available:
                raise KeyError(
                    f"FrameDropTransform: in_key {key!r} is not in the observation spec of the env "
                    f"it is attached to; available keys: {available}. To hold 'return_to_go', place "
                    "the transform after TargetReturn(..., out_keys=['return_to_go'])."
                )

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        added, _ = self._new_specs(observation_spec)
        for key, spec in added.items():
            observation_spec[key] = spec
        return observation_spec

    def transform_input_spec(self, input_spec: Composite) -> Composite:
        _, state = self._new_specs(self.parent.full_observation_spec)
        state_spec = input_spec["full_state_spec"]
        if state_spec is None:
            state_spec = Composite(shape=input_spec.shape, device=input_spec.device)
        for key, spec in state.items():
            state_spec[key] = spec
        input_spec["full_state_spec"] = state_spec
        return input_spec

    # -- seeding hook ---------------------------------------------------------------------
    def set_container(self, container) -> None:
        super().set_container(container)
        env = container
        while isinstance(env, Compose):  # not attached to an env yet: hooked when the Compose is
            ref = env.__dict__.get("_container")
            env = ref() if ref is not None else None
        if isinstance(env, TransformedEnv):
            hook = env.__dict__.get("set_seed")
            if not (isinstance(hook, _DropSeedHook) and hook.env is env):
                # TransformedEnv.set_seed only seeds the base env: hook it so that the drop
                # streams follow env.set_seed
                env.__dict__["set_seed"] = _DropSeedHook(env)
            # fail at attach time on keys / sizes the env does not have (specs are otherwise lazy)
            obs_spec = self.parent.full_observation_spec
            self._check_in_keys(obs_spec)
            self._set_batch_shape(torch.Size(obs_spec.shape))

    # -- reset ------------------------------------------------------------------------------
    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        batch_shape = tensordict_reset.batch_size
        if self._batch_shape != batch_shape:
            self._set_batch_shape(batch_shape)
        device = tensordict_reset.device
        if device is None:
            device = tensordict_reset.get(self.in_keys[0]).device
        reset = self._reset_mask(tensordict, batch_shape, device)
        # counter base: episode index << 32 (default streams) or 0 (explicit stream ids)
        if self._episode_index is None:
            self._episode_index = torch.zeros(batch_shape, dtype=torch.int64, device=device)
        elif self._episode_index.device != device:
            self._episode_index = self._episode_index.to(device)
        if self._stream_ids is None:
            base = self._episode_index << _EPISODE_SHIFT
        else:
            base = torch.zeros_like(self._episode_index)
        self._episode_index = self._episode_index + reset.long()
        full = bool(reset.all())
        scalar = (*batch_shape, 1)
        reset_ = reset.reshape(scalar)

        def keep_or(key, fresh):
            if full:
                return fresh
            old = tensordict.get(key, None)
            if old is None:
                return fresh
            return torch.where(reset_.reshape(reset_.shape + (1,) * (fresh.ndim - reset_.ndim)), fresh, old)

        for key, true_key in self._layout():
            value = tensordict_reset.get(key, None)
            if value is None:
                raise KeyError(
                    f"FrameDropTransform: in_key {key!r} is missing from the reset output "
                    f"(keys: {list(tensordict_reset.keys(True, True))})"
                )
            if true_key is not None:
                tensordict_reset.set(true_key, keep_or(true_key, value))
            if not full:
                tensordict_reset.set(key, keep_or(key, value))
        tensordict_reset.set(self.drop_span_key, keep_or(self.drop_span_key, torch.zeros(scalar, dtype=torch.int64, device=device)))
        tensordict_reset.set(self.dropped_key, keep_or(self.dropped_key, torch.zeros(scalar, dtype=torch.bool, device=device)))
        tensordict_reset.set(self._counter_key, keep_or(self._counter_key, base.reshape(scalar)))
        return tensordict_reset

    def _reset_mask(self, tensordict: TensorDictBase, batch_shape: torch.Size, device) -> torch.Tensor:
        reset_key = self.__dict__.get("_reset_key")
        if reset_key is None:
            reset_keys = self.parent.reset_keys if self.parent is not None else ["_reset"]
            if len(reset_keys) != 1:
                raise RuntimeError(
                    f"FrameDropTransform supports envs with a single reset key, got {reset_keys}"
                )
            reset_key = self.__dict__["_reset_key"] = reset_keys[0]
        reset = tensordict.get(reset_key, None)
        if reset is None:
            return torch.ones(batch_shape, dtype=torch.bool, device=device)
        if reset.ndim > len(batch_shape):
            reset = reset.flatten(len(batch_shape), -1).any(-1)
        return reset.reshape(batch_shape)

    def _reset_on_native_autoreset(self, tensordict, tensordict_reset):
        return self._reset(tensordict, tensordict_reset)

    # -- step ---------------------------------------------------------------------------------
    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        # Before the inner step, swap the held value (what the policy saw) and the true value:
        # the base env and the transforms before this one (e.g. TargetReturn, which computes the
        # next return-to-go from the current one) read the true value, and _step finds the held
        # one under the private key. ``tensordict`` is the structural copy made by ``inv``
        # (``clone(recurse=False)``, nested levels included), so the caller's data is untouched.
        for key, true_key in self._layout():
            if true_key is None:
                continue
            true = tensordict.get(true_key, None)
            if true is None:
                continue
            held = tensordict.get(key, None)
            tensordict.set(key, true)
            if held is not None:
                tensordict.set(true_key, held)
        return tensordict

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        counter = tensordict.get(self._counter_key, None)
        prev = tensordict.get(self.dropped_key, None)
        span = tensordict.get(self.drop_span_key, None)
        if counter is None or prev is None or span is None:
            raise KeyError(
                "FrameDropTransform: the step input lacks its state entries "
                f"({self._counter_key!r}, {self.dropped_key!r}, {self.drop_span_key!r}); "
                "step from the output of env.reset() (or step_mdp of a previous step)"
            )
        tables = self._tables(counter.device)
        if tables["python"]:
            dropped, new_span, new_counter, any_dropped = self._draw_python(tables, counter, prev, span)
        else:
            u = counter_uniform(self._seed_signed, tables["t_streams"], counter)
            dropped = u < torch.where(prev, tables["t_p_dd"], tables["t_p_kd"])
            new_span = torch.where(dropped, span + 1, torch.zeros_like(span))
            if self.max_drop_span is not None:
                new_span = new_span.clamp_max(self.max_drop_span)
            new_counter = counter + 1
            any_dropped = None  # unknown without a device sync; use torch.where
        for key, true_key in self._layout():
            fresh = next_tensordict.get(key)
            if true_key is not None:
                next_tensordict.set(true_key, fresh)
            if any_dropped is False:
                continue
            held = tensordict.get(key) if true_key is None else tensordict.get(true_key, None)
            if held is None:  # no swap happened (step input built by hand)
                held = tensordict.get(key)
            if any_dropped and tables["n"] == 1:
                next_tensordict.set(key, held.clone())
            else:
                mask = dropped.reshape(dropped.shape + (1,) * (fresh.ndim - dropped.ndim))
                next_tensordict.set(key, torch.where(mask, held, fresh))
        next_tensordict.set(self.drop_span_key, new_span)
        next_tensordict.set(self.dropped_key, dropped)
        next_tensordict.set(self._counter_key, new_counter)
        return next_tensordict

    def _draw_python(self, tables: dict, counter: torch.Tensor, prev: torch.Tensor, span: torch.Tensor):
        # same values as counter_uniform, in plain Python: small batches pay far less overhead
        max_span = self.max_drop_span
        shape, device = prev.shape, prev.device
        if tables["n"] == 1:
            c = counter.item()
            drop = (splitmix64_int(tables["stream_hash"][0] ^ (c & _MASK64)) >> 40) * _INV_2_24 < (
                tables["p_dd"][0] if prev.item() else tables["p_kd"][0]
            )
            k = span.item() + 1 if drop else 0
            if max_span is not None and k > max_span:
                k = max_span
            return (
                torch.full(shape, drop, dtype=torch.bool, device=device),
                torch.full(shape, k, dtype=torch.int64, device=device),
                torch.full(shape, c + 1, dtype=torch.int64, device=device),
                drop,
            )
        dropped, spans = [], []
        for h, c, d, k, pkd, pdd in zip(
            tables["stream_hash"], counter.flatten().tolist(), prev.flatten().tolist(), span.flatten().tolist(),
            tables["p_kd"], tables["p_dd"],
        ):
            drop = (splitmix64_int(h ^ (c & _MASK64)) >> 40) * _INV_2_24 < (pdd if d else pkd)
            dropped.append(drop)
            spans.append((k + 1 if max_span is None or k < max_span else max_span) if drop else 0)
        return (
            torch.tensor(dropped, dtype=torch.bool, device=device).view(shape),
            torch.tensor(spans, dtype=torch.int64, device=device).view(shape),
            counter + 1,
            any(dropped),
        )

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        raise NotImplementedError(
            "FrameDropTransform is an env transform (frames are dropped as the env steps); to drop "
            "frames in offline data use torchrl_defog.data.FrameDropSampler / torchrl_defog.drop."
        )

    def __repr__(self) -> str:
        procs = self.processes[0] if len(self.processes) == 1 else f"[{len(self.processes)} processes]"
        return (
            f"{type(self).__name__}(process={procs}, in_keys={self.in_keys}, "
            f"drop_span_key={self.drop_span_key!r}, dropped_key={self.dropped_key!r}, "
            f"max_drop_span={self.max_drop_span}, seed={self.seed})"
        )


def _iter_transforms(transform):
    if isinstance(transform, Compose):
        for t in transform.transforms:
            yield from _iter_transforms(t)
    else:
        yield transform


class _DropSeedHook:
    """``env.set_seed`` of a TransformedEnv holding FrameDropTransforms: seeds the base env as
    ``TransformedEnv.set_seed`` does, then re-seeds the drop streams. Survives pickling and
    deepcopy (SerialEnv deep-copies duplicated envs) bound to the copied env."""

    __slots__ = ("env",)

    def __init__(self, env: EnvBase):
        self.env = env

    def __call__(self, seed: Optional[int] = None, static_seed: bool = False):
        out = TransformedEnv.set_seed(self.env, seed, static_seed=static_seed)
        if seed is not None:
            for t in _iter_transforms(self.env.transform):
                if isinstance(t, FrameDropTransform):
                    t.reseed(seed)
        return out

    def __reduce__(self):
        return (_DropSeedHook, (self.env,))
