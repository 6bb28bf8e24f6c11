"""FrameDropTransform: the Random Dropping MDP of the paper (section 3.1) as a TorchRL transform."""
from __future__ import annotations

from collections.abc import Sequence
from typing import Optional, Union

import torch
from tensordict import NestedKey, TensorDictBase, unravel_key
from torchrl.data import Composite
from torchrl.envs import Transform, TransformedEnv
from torchrl.envs.transforms import Compose

from ..drop import DropProcess, RandomRateDrop
from ._frame_drop_config import check_max_drop_span, check_reset_keys, resolve_processes
from ._frame_drop_placement import FrameDropPlacementError, check_placement, register_placement_role
from ._frame_drop_specs import _COUNTER_KEY, _SPAN_KEY, added_specs, check_in_keys, held_layout
from ._frame_drop_streams import _EPISODE_SHIFT, _DropSeedHook, _DropStreams, _to_float32

__all__ = ["FrameDropTransform", "FrameDropPlacementError"]


class FrameDropTransform(_DropStreams, Transform):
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
        seed (int, optional): seed of the drop streams. ``None`` draws one from torch's default
            generator, once, at construction (``torch.empty((), dtype=torch.int64).random_()``,
            as TorchRL's own envs draw a missing seed), so ``torch.manual_seed(s)`` before
            building the transform fixes its drops; an explicit ``seed`` keeps its own streams
            whatever the torch RNG. ``env.set_seed(s)`` re-seeds the streams with ``s``.
        stream_ids (sequence of int, optional): one drop-stream id per sub-env (see "Random
            streams"). Defaults to the sub-env's flat batch index.

    Random streams:
        Draws never use the global torch RNG (only ``seed=None`` takes one value from it, at
        construction). The draw of step ``c`` of sub-env ``i`` is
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
        ``state_dict()`` / ``load_state_dict()`` (of the transform or of the env) save and restore
        the seed, the stream ids and the episode count, so a restored env continues the same
        streams (the draw counter of a running episode travels in the env's data).

        Batched envs: placed *outside* a batched env (``TransformedEnv(ParallelEnv(...), t)``),
        one transform draws an independent stream per sub-env. Placed *inside* the workers
        (``ParallelEnv(n, lambda: TransformedEnv(base, FrameDropTransform(p, seed=0)))``), every
        worker builds its own copy from the same arguments: with the same ``seed`` and default
        streams **all workers draw the same stream and drop in lockstep**. Call
        ``env.set_seed(s)`` on the batched env (TorchRL gives each worker its own seed, and this
        transform follows it), or give each worker its own ``seed`` / ``stream_ids`` (e.g.
        through ``create_env_kwargs``). ``seed=None`` does not help there: each worker draws
        from its own process's torch generator, which starts alike in every worker (``fork``
        copies the parent's state, ``spawn`` starts from torch's default seed).

    Placement:
        Place it after the transforms that produce the entries it holds and *before* any
        transform that derives new entries from them. In TorchRL's Decision Transformer pipeline
        (``sota-implementations/decision_transformer``: ``RewardScaling``,
        ``TargetReturn(mode="reduce")``, ``TensorDictPrimer``, ``DoubleToFloat``,
        ``ObservationNorm``, ``UnsqueezeTransform(-2, in_keys=[observation, action,
        return_to_go], out_keys=[*_cat])``, ``CatFrames(dim=-2, in_keys=[*_cat])``) put it right
        after ``TargetReturn``, with ``in_keys=["observation", "return_to_go"]`` (anywhere
        before ``UnsqueezeTransform`` is equivalent: the transforms in between rewrite keys in
        place). The ``*_cat`` windows are then built from the held frames.

        Placed after a transform whose ``in_keys`` meet its ``in_keys`` and whose ``out_keys``
        differ (``UnsqueezeTransform`` / ``CatFrames`` to ``*_cat``, any derived copy), it would
        run and drop frames while the derived entries the policy reads stay true: the policy
        would never see a drop. That placement raises a
        :class:`~torchrl_defog.envs.frame_drop.FrameDropPlacementError` (a ``ValueError``) naming
        the earlier transform (class, ``in_keys -> out_keys``) and where to put this one: when it
        is attached (``TransformedEnv``, ``append_transform``, ``Compose``), or, if the chain
        changes later (``insert_transform``) or the earlier keys are not known yet, at the first
        reset (or spec query). Allowed before it: in-place transforms (``out_keys == in_keys``:
        ``DoubleToFloat``, ``ObservationNorm``, in-place ``CatFrames``), derived entries that it
        holds too, and plain copies (``RenameTransform(..., create_copy=True)``), which keep the
        true value on purpose. Transforms inside the sub-envs of a batched base env are not
        inspected.

    Return-to-go:
        The return-to-go an agent sees under frame dropping is the one of the last delivered
        frame: target minus the cumulative true reward up to that frame. Compose a
        ``TargetReturn(target, out_keys=["return_to_go"], mode="reduce")`` *before* this
        transform and list ``"return_to_go"`` in ``in_keys``. ``TargetReturn`` computes the next
        value from the current one, so the held (stale) value must not feed it: for every held
        entry that the env below reads as a step input (its state spec, as ``return_to_go``
        here), this transform keeps the true latest value in the state (under a private
        ``"_frame_drop_true_<key>"`` entry) and restores it before the inner step. The true
        ``reward`` is never modified.

    What each side of the chain sees:
        - *After it* (later transforms, the policy): the held values under ``in_keys``. A dropped
          step repeats exactly what this transform emitted at the last delivered frame, kept in
          a private ``"_frame_drop_held_<key>"`` state entry, so later transforms may rewrite or
          reshape the public entries (``ObservationNorm``, in-place ``CatFrames``,
          ``UnsqueezeTransform``, ...): they process a held frame as they would a delivered one,
          never twice, and their specs stay right. The state spec holds only the private entries
          (draw counter, drop span, held values, true values); ``drop_span_key`` and
          ``dropped_key`` are outputs.
        - *Before it* (earlier transforms, the base env): entries of ``in_keys`` that the env
          below declares as step inputs (in its state spec, as ``TargetReturn`` and
          ``StepCounter`` declare theirs) are restored to their true value before the inner
          step. Any other root entry of the step input is, as in any TorchRL chain, what the
          whole chain emitted at the previous step: a transform before this one that reads the
          root ``observation`` in its ``_step`` without declaring it in its state spec sees the
          held (and post-processed) one. The new values a step produces reach this transform
          true, whatever it held before.

    Performance:
        Batches of up to 8 sub-envs on CPU draw in plain Python (same values as
        ``counter_uniform``), larger or accelerator batches with vectorised tensor ops; either way
        no per-step spec lookup or device sync. The private held entries are registered in the
        state spec, so a :class:`~torchrl.envs.ParallelEnv` with the transform inside its
        workers copies them to the workers at each step (one extra copy of the observation).

    Examples:
        >>> import textwrap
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
        >>> # ... and the return-to-go is target minus the true reward up to the last
        >>> # delivered frame
        >>> reward = data["next", "reward"].squeeze(-1)
        >>> # frames 0..10
        >>> true_rtg = torch.cat([torch.tensor([3600.0]), 3600.0 - reward.cumsum(0)])
        >>> last_delivered = torch.arange(1, 11) - data["next", "drop_span"].squeeze(-1)
        >>> torch.allclose(data["next", "return_to_go"].squeeze(-1), true_rtg[last_delivered])
        True
        >>> # transforms after it process a held frame once, as they would a delivered one
        >>> from torchrl.envs import ObservationNorm
        >>> env = TransformedEnv(GymEnv("Pendulum-v1"), Compose(
        ...     FrameDropTransform(0.5, seed=0), ObservationNorm(loc=1.0, scale=2.0,
        ...                                                      in_keys=["observation"])))
        >>> data = env.rollout(8)
        >>> dropped = data["next", "frame_dropped"].squeeze(-1)
        >>> held = data["next", "observation"][dropped] == data["observation"][dropped]
        >>> bool(dropped.any()), bool(held.all())
        (True, True)
        >>> # after a transform that derives a window from the observation it is refused
        >>> from torchrl.envs import UnsqueezeTransform
        >>> env = TransformedEnv(GymEnv("Pendulum-v1"),
        ...                      UnsqueezeTransform(-2, in_keys=["observation"],
        ...                                         out_keys=["observation_cat"]))
        >>> try:
        ...     env.append_transform(FrameDropTransform(0.5, seed=0))
        ... except ValueError as err:
        ...     print(textwrap.fill(str(err), 80))
        FrameDropTransform(in_keys=['observation']) is placed after
        UnsqueezeTransform(in_keys=['observation'] -> out_keys=['observation_cat']),
        which derives 'observation_cat' from 'observation': those entries are built from
        true frames, so a policy reading them never sees a drop; place
        FrameDropTransform before UnsqueezeTransform (in a TorchRL Decision Transformer
        pipeline: right after TargetReturn, before UnsqueezeTransform and CatFrames)
        >>> # seed=None draws the seed from torch's default generator: torch.manual_seed
        >>> # fixes it
        >>> _ = torch.manual_seed(0); a = FrameDropTransform(0.5)
        >>> _ = torch.manual_seed(0); b = FrameDropTransform(0.5)
        >>> a.seed == b.seed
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
        self.max_drop_span = check_max_drop_span(max_drop_span)
        self.processes = self._resolve_processes(drop_rate, process)
        self._rate_arg = "drop_rate" if process is None else "process"
        # fixed probabilities (a RandomRateDrop's come from its episode's rate at each step)
        fixed = [not isinstance(p, RandomRateDrop) for p in self.processes]
        self._p_kd = [_to_float32(float(p.drop_probability(torch.zeros((), dtype=torch.bool)))) if f else 0.0
                      for p, f in zip(self.processes, fixed)]
        self._p_dd = [_to_float32(float(p.drop_probability(torch.ones((), dtype=torch.bool)))) if f else 0.0
                      for p, f in zip(self.processes, fixed)]
        self.__dict__["_pairs"] = None
        self._counter_key = _COUNTER_KEY
        self._batch_shape: Optional[torch.Size] = None
        self.stream_ids = stream_ids
        if seed is None:  # from torch's default generator, as TorchRL's own envs draw theirs
            seed = int(torch.empty((), dtype=torch.int64).random_().item())
        self.reseed(seed)

    # -- configuration (the stream state: seed, stream ids, batch shape, draws: _DropStreams) --
    _resolve_processes = staticmethod(resolve_processes)
    _check_reset_keys = staticmethod(check_reset_keys)

    # -- specs ------------------------------------------------------------------------------
    def _layout(self) -> list:
        """``[(key, held_key, true_key or None)]`` for every entry of ``in_keys``.

        ``held_key`` (``"_frame_drop_held_<key>"``) keeps what this transform emitted at the last
        delivered frame, whatever later transforms do with ``key``. ``true_key``
        (``"_frame_drop_true_<key>"``) keeps the true latest value of the held entries that the
        env below reads as step inputs (its state spec, e.g. the ``return_to_go`` of a
        ``TargetReturn``), so that they can be restored before its step."""
        pairs = self.__dict__.get("_pairs")
        if pairs is None:  # first use, or the chain changed (empty_cache): check the placement again
            check_placement(self)
            parent = self.parent
            state_spec = parent.full_state_spec if parent is not None else None
            pairs = held_layout(self.in_keys, state_spec)
            self.__dict__["_pairs"] = pairs
        return pairs

    def empty_cache(self) -> None:
        self.__dict__["_pairs"] = None
        super().empty_cache()

    def _new_specs(self, observation_spec: Composite) -> tuple:
        """Specs of the entries this transform adds: (observation entries, state entries)."""
        self._set_batch_shape(torch.Size(observation_spec.shape))
        self._check_in_keys(observation_spec)
        return added_specs(observation_spec, self._layout(), self.max_drop_span, self.drop_span_key, self.dropped_key)

    def _check_in_keys(self, observation_spec: Composite) -> None:
        check_in_keys(self.in_keys, observation_spec)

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
            parent = self.parent
            self._check_reset_keys(parent.reset_keys)
            obs_spec = parent.full_observation_spec
            self._check_in_keys(obs_spec)
            self._set_batch_shape(torch.Size(obs_spec.shape))
        # refuse a place after a transform deriving new entries from the held ones; in a Compose
        # not yet attached only the earlier siblings are known: checked again on first use
        check_placement(self)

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

        for key, held_key, true_key in self._layout():
            value = tensordict_reset.get(key, None)
            if value is None:
                raise KeyError(
                    f"FrameDropTransform: in_key {key!r} is missing from the reset output "
                    f"(keys: {list(tensordict_reset.keys(True, True))})"
                )
            held = keep_or(held_key, value)
            tensordict_reset.set(held_key, held)
            if not full:  # sub-envs that are not reset keep what they emitted
                tensordict_reset.set(key, held)
            if true_key is not None:
                tensordict_reset.set(true_key, keep_or(true_key, value))
        span = keep_or(_SPAN_KEY, torch.zeros(scalar, dtype=torch.int64, device=device))
        tensordict_reset.set(_SPAN_KEY, span)
        tensordict_reset.set(self.drop_span_key, span.clone())
        tensordict_reset.set(self.dropped_key, span > 0)
        tensordict_reset.set(self._counter_key, keep_or(self._counter_key, base.reshape(scalar)))
        return tensordict_reset

    def _reset_mask(self, tensordict: TensorDictBase, batch_shape: torch.Size, device) -> torch.Tensor:
        reset_key = self.__dict__.get("_reset_key")
        if reset_key is None:
            reset_keys = self.parent.reset_keys if self.parent is not None else ["_reset"]
            self._check_reset_keys(reset_keys)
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
        # Before the inner step, restore the true value of the held entries that the env below
        # reads as step inputs (e.g. TargetReturn computes the next return-to-go from the current
        # one). ``tensordict`` is the structural copy made by ``inv`` (``clone(recurse=False)``,
        # nested levels included), so the caller's data (what the policy saw) is untouched.
        for key, _, true_key in self._layout():
            if true_key is not None:
                true = tensordict.get(true_key, None)
                if true is not None:
                    tensordict.set(key, true)
        return tensordict

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        layout = self._layout()
        counter = tensordict.get(self._counter_key, None)
        span = tensordict.get(_SPAN_KEY, None)
        held_values = [tensordict.get(held_key, None) for _, held_key, _ in layout]
        if counter is None or span is None or any(h is None for h in held_values):
            raise KeyError(
                "FrameDropTransform: the step input lacks its state entries "
                f"({[self._counter_key, _SPAN_KEY, *(h for _, h, _ in layout)]}); "
                "step from the output of env.reset() (or step_mdp of a previous step)"
            )
        tables = self._tables(counter.device)
        if tables["python"]:
            dropped, new_span, new_counter, any_dropped = self._draw_python(tables, counter, span)
        else:  # any_dropped is None: unknown without a device sync; use torch.where
            dropped, new_span, new_counter, any_dropped = self._draw_tensor(tables, counter, span)
        for (key, held_key, true_key), held in zip(layout, held_values):
            fresh = next_tensordict.get(key)
            if true_key is not None:
                next_tensordict.set(true_key, fresh)
            if any_dropped is False:
                out = fresh
            elif any_dropped and tables["n"] == 1:
                out = held.clone()
            else:
                mask = dropped.reshape(dropped.shape + (1,) * (fresh.ndim - dropped.ndim))
                out = torch.where(mask, held, fresh)
            next_tensordict.set(key, out)
            next_tensordict.set(held_key, out)
        next_tensordict.set(_SPAN_KEY, new_span)
        next_tensordict.set(self.drop_span_key, new_span.clone())
        next_tensordict.set(self.dropped_key, dropped)
        next_tensordict.set(self._counter_key, new_counter)
        return next_tensordict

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


def _describe(transform: FrameDropTransform) -> str:
    procs = transform.processes
    what = procs[0] if len(procs) == 1 else f"[{len(procs)} processes]"
    return f"FrameDropTransform(process={what}, in_keys={list(transform.in_keys)})"


register_placement_role(FrameDropTransform, "drop_process", describe=_describe)
