"""FrameDropStorage: a TensorStorage that reads dropped frames where the drop mask says so."""
from __future__ import annotations

import math
from typing import Optional, Sequence

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data.replay_buffers.storages import TensorStorage

from ..drop import counter_uniform
from .mask import DropState, FrameDropWindow, SampleKeys
from .trajectories import check_flat_data

__all__ = ["FrameDropStorage", "FrameDropWindow", "PLACEHOLDERS"]

#: What a dropped frame is replaced with (the paper's Appendix C.2 ablations, and ``"predicted"``:
#: a learned dynamics model's rollout from the last delivered frame).
PLACEHOLDERS = ("last", "zeros", "noise", "predicted")


def _next(key: NestedKey) -> NestedKey:
    """``("next", key)`` for a string or nested key."""
    return ("next", key) if isinstance(key, str) else ("next", *key)


def _integer_index(index):
    """An integer-array index (numpy array or list of ints) as a tensor; anything else as is."""
    if isinstance(index, np.ndarray) and index.dtype.kind in "iu":
        return torch.from_numpy(index.astype(np.int64, copy=False))
    if isinstance(index, list) and index and all(isinstance(i, (int, np.integer)) and not isinstance(i, bool) for i in index):
        return torch.tensor(index, dtype=torch.int64)
    return index


class FrameDropStorage(TensorStorage):
    """A :class:`~torchrl.data.TensorStorage` over a flat dataset that serves frame-dropped reads.

    It pairs with :class:`~torchrl_defog.data.FrameDropSampler`, which decides which frames are
    dropped and hands over each batch of windows it draws. For such a batch, :meth:`get` gathers
    every key exactly once: the observation and return-to-go at ``index - drop_span`` (the last
    delivered frame), all other keys (action, timestep, ``"next"`` entries, ...) at the true
    index. It then applies the placeholder, zeroes the right padding and writes ``"drop_span"``
    (int64 ``[..., 1]``), ``"frame_dropped"`` (bool ``[..., 1]``) and the sampler's validity mask
    into the data, so that the replay buffer's transforms, which run before the sampler's info is
    written into the sample, already see them (and a ``RenameTransform`` renames them for good).
    The names are the sampler's ``tensor_keys``
    (:meth:`~torchrl_defog.data.FrameDropSampler.set_keys`), which also rename the
    ``"observation"``, ``"return_to_go"`` and ``"action"`` entries of the read.

    Other integer-array indices (a tensor, a numpy array or a list of ints:
    ``rb.storage[torch.tensor([...])]`` and ``rb[torch.tensor([...])]``, which TorchRL passes on
    as a numpy array) get the same dropped view under the sampler's current mask, all steps
    valid; single integers, slices (``storage[:]``) and boolean masks read the raw dataset.

    Args:
        storage (TensorDictBase): the flat dataset ``[N]``.

    Keyword Args:
        observation_keys (sequence of NestedKey): the frame entries that are dropped.
            Defaults to ``("observation",)``.
        return_to_go_key (NestedKey): dropped like the observation. Defaults to ``"return_to_go"``.
        placeholder (str): what a dropped frame becomes: ``"last"`` (default, the last delivered
            frame, as in the paper), ``"zeros"`` (observation and return-to-go zeroed), or
            ``"noise"``: the last delivered observation plus Gaussian noise fitted to the
            dataset's step-to-step changes ``next_obs - obs`` (mean ``mu``, std ``sigma`` per
            feature), added up over the span: ``N(k mu, k sigma^2) * noise_scale`` for span
            ``k``; the return-to-go stays the last delivered one. The noise is a pure function
            of the mask draw and the transition index: fixed while the mask is. Or
            ``"predicted"``: the rollout of ``predictor`` from the last delivered frame through
            the dataset's true actions since, what
            :class:`~torchrl_defog.envs.PredictedFrameTransform` gives the policy at test time;
            the return-to-go stays the last delivered one. The fill of the whole dataset is
            computed once per mask (at each re-draw), vectorised over the steps of equal span.
        predictor (DynamicsModel, optional): the model of ``placeholder="predicted"`` (one
            observation key, the model's observation).
        noise_scale (float): scale of the ``"noise"`` placeholder (the paper tries 0.1 and 0.5).
        drop_action (bool): also drop the action input (the paper's "drop action" ablation): the
            sample's ``action_key`` then holds the last delivered action (zeros with
            ``placeholder="zeros"``) and the true action moves to ``action_target_key`` (point the
            loss there, e.g. ``DTLoss.set_keys(action_target="action_target")``).
        drop_next (bool): also give ``("next", observation)`` as the agent sees it: the next
            frame, or the held frame when step ``i + 1`` is dropped, with
            ``("next", "drop_span")`` / ``("next", "frame_dropped")``. A trajectory's final next
            observation counts as delivered. Used for transition-level learners (TD3+BC masked).
        device: the storage device (the data is moved there). Defaults to CPU.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_defog.data import FrameDropStorage
        >>> data = TensorDict({"observation": torch.zeros(10, 3),
        ...                    "return_to_go": torch.zeros(10, 1),
        ...                    "episode": torch.zeros(10, dtype=torch.long)}, [10])
        >>> storage = FrameDropStorage(data, placeholder="zeros")
        >>> len(storage), storage.placeholder
        (10, 'zeros')
    """

    def __init__(
        self,
        storage: TensorDictBase,
        *,
        observation_keys: Sequence[NestedKey] = ("observation",),
        return_to_go_key: NestedKey = "return_to_go",
        placeholder: str = "last",
        noise_scale: float = 1.0,
        predictor=None,
        drop_action: bool = False,
        action_key: NestedKey = "action",
        action_target_key: NestedKey = "action_target",
        drop_next: bool = False,
        device="cpu",
    ):
        check_flat_data(storage, "storage")
        storage = storage.to(device)
        super().__init__(storage, device=device)
        self._set_last_cursor(storage.shape[0] - 1)  # pre-filled: dumps() saves all of it
        self.observation_keys = tuple(observation_keys)
        self.return_to_go_key = return_to_go_key
        self.drop_action = bool(drop_action)
        self.action_key = action_key
        self.action_target_key = action_target_key
        self.drop_next = bool(drop_next)
        required = [*self.observation_keys, return_to_go_key]
        if self.drop_action:
            required.append(action_key)
        if self.drop_next:
            required += [_next(k) for k in self.observation_keys]
        missing = [k for k in required if storage.get(k, None) is None]
        if missing:
            raise KeyError(
                f"FrameDropStorage: the data lacks {missing}; found keys "
                f"{sorted(map(str, storage.keys(True, True)))}"
            )
        self._noise_stats = None
        self.predictor = None
        self._fill = None  # (the spans it was computed for, the filled frames [N, ...])
        self.set_placeholder(placeholder, noise_scale, predictor=predictor)
        self._pending: Optional[FrameDropWindow] = None
        self.drop_state: Optional[DropState] = None  # the mask of the last window handed over

    def set_placeholder(self, placeholder: str, noise_scale: Optional[float] = None, *, predictor=None) -> None:
        """Change the placeholder of dropped frames (the noise scale, the predictor) between stages."""
        if placeholder not in PLACEHOLDERS:
            raise ValueError(f"placeholder must be one of {PLACEHOLDERS}, got {placeholder!r}")
        if predictor is not None:
            self._set_predictor(predictor)
        if placeholder == "predicted" and self.predictor is None:
            raise ValueError("placeholder='predicted' needs predictor=DynamicsModel(...) (`defog dynamics` trains one)")
        if noise_scale is not None:
            noise_scale = float(noise_scale)
            if not math.isfinite(noise_scale) or noise_scale < 0:
                raise ValueError(f"noise_scale must be a finite number >= 0, got {noise_scale!r}")
            self.noise_scale = noise_scale
        if placeholder == "noise" and self._noise_stats is None:
            self._noise_stats = {k: self._step_change_stats(k) for k in self.observation_keys}
        self.placeholder = placeholder

    def _set_predictor(self, predictor) -> None:
        from ..modules.dynamics import DynamicsModel

        if not isinstance(predictor, DynamicsModel):
            raise TypeError(f"predictor must be a DynamicsModel, got {type(predictor).__name__}")
        if len(self.observation_keys) != 1:
            raise ValueError(f"placeholder='predicted' fills one observation key, got observation_keys="
                             f"{list(self.observation_keys)}")
        obs = self._storage.get(self.observation_keys[0])
        act = self._storage.get(self.action_key, None)
        if act is None or obs.shape[1:] != (predictor.observation_dim,) or act.shape[1:] != (predictor.action_dim,):
            raise ValueError(
                f"predictor: a DynamicsModel({predictor.observation_dim}, {predictor.action_dim}) does not fit "
                f"the data's {self.observation_keys[0]!r} {tuple(obs.shape[1:])} and {self.action_key!r} "
                f"{None if act is None else tuple(act.shape[1:])}"
            )
        self.predictor = predictor.to(obs.device).eval()
        self._fill = None

    def predicted_frames(self, span: torch.Tensor) -> torch.Tensor:
        """The frames of the whole dataset as ``placeholder="predicted"`` reads them under drop
        spans ``span`` (``[N]``): the true frame where the span is 0, else the predictor's
        rollout from the frame ``span`` steps back through the true actions since. A step of
        span ``d`` is one prediction from its predecessor (span ``d - 1``), so the dataset takes
        ``max(span)`` batched calls of the model, one per span value. Cached per mask."""
        cached = self._fill
        if cached is not None and cached[0] is span:
            return cached[1]
        key = self.observation_keys[0]
        src = self._src()
        obs, act = src.get(key), src.get(self.action_key)
        fill = obs.clone()
        if span.numel() and bool(((span[1:] > 0) & (span[1:] != span[:-1] + 1)).any() | (span[:1] > 0).any()):
            raise ValueError("placeholder='predicted' needs drop spans (a span grows by one per dropped step); "
                             "it does not combine with train-time frame delays")
        max_span = int(span.max()) if span.numel() else 0
        with torch.no_grad():
            for d in range(1, max_span + 1):
                idx = (span == d).nonzero().squeeze(-1)
                for lo in range(0, idx.numel(), 1 << 16):
                    i = idx[lo:lo + (1 << 16)]
                    pred, _, _ = self.predictor.predict(fill[i - 1].float(), act[i - 1].float())
                    fill[i] = pred.to(fill.dtype)
        self._fill = (span, fill)
        return fill

    def _step_change_stats(self, key):
        next_key = _next(key)
        obs, nxt = self._storage.get(key), self._storage.get(next_key, None)
        if nxt is None:
            raise KeyError(f"placeholder='noise' needs {next_key!r} to measure step-to-step changes")
        total = torch.zeros(obs.shape[1:], dtype=torch.float64)
        total_sq = torch.zeros_like(total)
        n = obs.shape[0]
        for lo in range(0, n, 1 << 16):  # chunked: image observations would not fit twice
            d = nxt[lo : lo + (1 << 16)].double() - obs[lo : lo + (1 << 16)].double()
            total += d.sum(0)
            total_sq += d.square().sum(0)
        mean = total / n
        std = (total_sq / n - mean.square()).clamp_min(0).sqrt()
        return mean.to(torch.float32), std.to(torch.float32)

    # -- reading -------------------------------------------------------------------------
    def get(self, index):
        pending, self._pending = self._pending, None
        index = _integer_index(index)
        if not isinstance(index, torch.Tensor) or index.dtype == torch.bool:
            return super().get(index)
        if pending is not None and pending.index is index:
            window = pending
            self.drop_state = pending.state
        elif self.drop_state is not None and self.drop_state.span is not None:
            window = self.drop_state.window_for(index)
        else:
            return super().get(index)
        return self._read(window)

    def _src(self):
        if self._is_full:
            return self._storage
        return self._storage[: self._len_along_dim0]

    def _read(self, window: FrameDropWindow):
        src = self._src()
        held_keys = [*self.observation_keys, self.return_to_go_key]
        if self.drop_action:
            held_keys.append(self.action_key)
        out = src.exclude(*held_keys[:-1] if self.drop_action else held_keys)[window.index]
        held = src.select(*held_keys)[window.read_index]
        span = window.drop_span
        dropped = span > 0
        if self.drop_action:
            out.rename_key_(self.action_key, self.action_target_key)
        if self.drop_next:
            self._next_frames(out, held, window)
        for key in held_keys:
            held.set(key, self._placeholder(key, held.get(key), window.index, span, dropped))
        out.update(held)
        mask = window.mask
        if mask is not None and out.device is not None and out.device.type != "cpu":
            # zero the padding without reading the mask on the host
            out = out.apply(lambda t: torch.where(mask.view(mask.shape + (1,) * (t.ndim - mask.ndim)), t,
                                                  torch.zeros((), dtype=t.dtype, device=t.device)))
        elif mask is not None and not bool(mask.all()):
            out[~mask] = 0
        keys = window.state.keys
        _rename(out, keys)
        out.set(keys.drop_span, span.unsqueeze(-1))
        out.set(keys.frame_dropped, dropped.unsqueeze(-1))
        if window.mask is not None:
            out.set(keys.mask, window.mask)
        return out

    def _placeholder(self, key, value, index, span, dropped):
        if self.placeholder == "last" or (key not in self.observation_keys and self.placeholder in ("noise", "predicted")):
            return value
        cond = dropped.view(dropped.shape + (1,) * (value.ndim - dropped.ndim))
        if self.placeholder == "predicted":
            fill = self.predicted_frames(self.drop_state.span)
            return torch.where(cond, fill[index.clamp_max(fill.shape[0] - 1)], value)
        if self.placeholder == "zeros":
            return torch.where(cond, torch.zeros((), dtype=value.dtype), value)
        return value + self._noise(key, index, span, value)

    def _noise(self, key, index, span, value):
        """``noise_scale * N(k mu, k sigma^2)`` per frame: a pure function of (mask draw, index)."""
        mean, std = self._noise_stats[key]
        feat = value.shape[index.ndim :]
        d = max(1, math.prod(feat))
        seed = self._current_noise_seed() + self.observation_keys.index(key)  # one stream per key
        stream = torch.arange(d, dtype=torch.int64, device=index.device)
        counter = index.unsqueeze(-1)
        u1 = counter_uniform(seed, 2 * stream, counter)
        u2 = counter_uniform(seed, 2 * stream + 1, counter)
        z = torch.sqrt(-2.0 * torch.log1p(-u1)) * torch.cos(2.0 * math.pi * u2)
        z = z.view(*index.shape, *feat)
        k = span.to(value.dtype).view(span.shape + (1,) * len(feat))
        return (self.noise_scale * (k * mean + k.sqrt() * std * z)).to(value.dtype)

    def _current_noise_seed(self) -> int:
        return 0 if self.drop_state is None else self.drop_state.noise_seed

    def _next_frames(self, out, held, window: FrameDropWindow):
        """The next observation as the agent sees it (``drop_next=True``)."""
        nxt, next_dropped = window.state.next_dropped(window.index)
        next_span = torch.where(next_dropped, window.drop_span + 1, torch.zeros_like(window.drop_span))
        for key in self.observation_keys:
            next_key = _next(key)
            frame = self._placeholder(key, held.get(key), nxt, next_span, next_dropped)
            cond = next_dropped.view(next_dropped.shape + (1,) * (frame.ndim - next_dropped.ndim))
            out.set(next_key, torch.where(cond, frame, out.get(next_key)))
        keys = window.state.keys
        out.set(_next(keys.drop_span), next_span.unsqueeze(-1))
        out.set(_next(keys.frame_dropped), next_dropped.unsqueeze(-1))

    def __getstate__(self):
        state = super().__getstate__()
        state["_pending"] = None
        return state


def _rename(out: TensorDictBase, keys: SampleKeys) -> None:
    """Give the read's ``"observation"`` / ``"return_to_go"`` / ``"action"`` entries (and their
    ``("next", ...)`` twins) the names of ``keys``."""
    for old, new in keys.renames().items():
        if out.get(old, None) is None:
            raise KeyError(
                f"set_keys({old}={new!r}) renames the sample's {old!r} entry, but the read has none "
                f"(keys: {sorted(map(str, out.keys(True, True)))})"
            )
        out.rename_key_(old, new)
        if out.get(_next(old), None) is not None:
            out.rename_key_(_next(old), _next(new))
