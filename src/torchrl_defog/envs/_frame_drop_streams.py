"""Per-sub-env drop streams of :class:`~torchrl_defog.envs.FrameDropTransform`, and their seeding hook.

The draw of step ``c`` of sub-env ``i`` is ``counter_uniform(seed, stream_i, c)``. The
transform's share of that state (seed, stream ids, episode count, batch shape, the draw tables
built from them) lives in :class:`_DropStreams`, which the transform inherits;
:class:`_DropSeedHook` makes ``env.set_seed`` re-seed it.
"""
from __future__ import annotations

import operator
from typing import Optional

import torch
from torchrl.envs import EnvBase, TransformedEnv
from torchrl.envs.transforms import Compose

from ..drop import RandomRateDrop, counter_uniform, splitmix64_int
from ..drop.random_rate import RATE_STREAM_SALT

_MASK64 = (1 << 64) - 1
# batches up to this size draw in plain Python (identical values, far less per-step overhead)
_PY_DRAW_MAX = 8
# per-episode draw counters start at episode_index << 32 (default streams)
_EPISODE_SHIFT = 32
_INV_2_24 = 1.0 / (1 << 24)


def _to_float32(p: float) -> float:
    # drop probabilities are compared in float32 on the tensor path; do the same in Python
    return float(torch.tensor(p, dtype=torch.float32))


class _DropStreams:
    """The drop-stream state of :class:`~torchrl_defog.envs.FrameDropTransform` (a mixin: the
    transform sets ``processes``, ``_rate_arg``, ``_p_kd`` / ``_p_dd``, ``max_drop_span`` and
    ``_batch_shape`` in its ``__init__``)."""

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
            procs = self.processes * n if len(self.processes) == 1 else list(self.processes)
            # sub-envs whose process draws a rate per episode: (index, process)
            random = [(i, p) for i, p in enumerate(procs) if isinstance(p, RandomRateDrop)]
            groups = {}
            for i, p in random:
                groups.setdefault(p, []).append(i)
            tables = {
                "n": n,
                "random": random,
                "random_groups": [(p, torch.tensor(ix, dtype=torch.int64, device=device)) for p, ix in groups.items()],
                "rate_hash": [splitmix64_int(seed_hash ^ ((streams[i] ^ RATE_STREAM_SALT) & _MASK64))
                              for i, _ in random],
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

    def _draw_python(self, tables: dict, counter: torch.Tensor, span: torch.Tensor):
        # same values as counter_uniform, in plain Python: small batches pay far less overhead.
        # The previous frame was dropped iff its span is > 0.
        max_span = self.max_drop_span
        shape, device = span.shape, span.device
        p_kd, p_dd = tables["p_kd"], tables["p_dd"]
        if tables["random"]:  # this step's probabilities of the sub-envs with a rate per episode
            p_kd, p_dd, c_all = list(p_kd), list(p_dd), counter.flatten().tolist()
            for (i, proc), h in zip(tables["random"], tables["rate_hash"]):
                p_kd[i], p_dd[i] = proc.env_probabilities_int(h, c_all[i])
        if tables["n"] == 1:
            c, k_prev = counter.item(), span.item()
            drop = (splitmix64_int(tables["stream_hash"][0] ^ (c & _MASK64)) >> 40) * _INV_2_24 < (
                p_dd[0] if k_prev > 0 else p_kd[0]
            )
            k = k_prev + 1 if drop else 0
            if max_span is not None and k > max_span:
                k = max_span
            return (
                torch.full(shape, drop, dtype=torch.bool, device=device),
                torch.full(shape, k, dtype=torch.int64, device=device),
                torch.full(shape, c + 1, dtype=torch.int64, device=device),
                drop,
            )
        dropped, spans = [], []
        for h, c, k, pkd, pdd in zip(
            tables["stream_hash"], counter.flatten().tolist(), span.flatten().tolist(), p_kd, p_dd,
        ):
            drop = (splitmix64_int(h ^ (c & _MASK64)) >> 40) * _INV_2_24 < (pdd if k > 0 else pkd)
            dropped.append(drop)
            spans.append((k + 1 if max_span is None or k < max_span else max_span) if drop else 0)
        return (
            torch.tensor(dropped, dtype=torch.bool, device=device).view(shape),
            torch.tensor(spans, dtype=torch.int64, device=device).view(shape),
            counter + 1,
            any(dropped),
        )

    def _draw_tensor(self, tables: dict, counter: torch.Tensor, span: torch.Tensor):
        # vectorised (large or accelerator batches); whether any frame was dropped is unknown
        # without a device sync: None
        u = counter_uniform(self._seed_signed, tables["t_streams"], counter)
        p_kd, p_dd = tables["t_p_kd"], tables["t_p_dd"]
        if tables["random"]:  # sub-envs with a rate per episode: this step's probabilities
            p_kd, p_dd = p_kd.clone(), p_dd.clone()
            flat_kd, flat_dd = p_kd.view(-1), p_dd.view(-1)
            streams, counters = tables["t_streams"].view(-1), counter.reshape(-1)
            for proc, ix in tables["random_groups"]:
                flat_kd[ix], flat_dd[ix] = proc.env_probabilities(self._seed_signed, streams[ix], counters[ix])
        dropped = u < torch.where(span > 0, p_dd, p_kd)
        new_span = torch.where(dropped, span + 1, torch.zeros_like(span))
        if self.max_drop_span is not None:
            new_span = new_span.clamp_max(self.max_drop_span)
        new_counter = counter + 1
        return dropped, new_span, new_counter, None

    # -- state_dict -------------------------------------------------------------------------
    def get_extra_state(self) -> dict:
        """The drop streams' state, saved by ``state_dict()`` (plain data and tensors only).

        The seed, the explicit stream ids and the per-sub-env episode count (which sets the
        draw counter of the next episode with default streams). The per-step draw counter of a
        running episode lives in the env's data (``"_frame_drop_counter"``), next to the held
        frames, as any TorchRL env state does.
        """
        episodes = self._episode_index
        return {
            "seed": int(self.seed),
            "stream_ids": None if self._stream_ids is None else list(self._stream_ids),
            "episode_index": None if episodes is None else episodes.detach().cpu().clone(),
        }

    def set_extra_state(self, state: dict) -> None:
        """Restore what :meth:`get_extra_state` saved (``load_state_dict`` calls it)."""
        if not isinstance(state, dict) or not {"seed", "stream_ids", "episode_index"} <= set(state):
            raise ValueError(
                "FrameDropTransform.load_state_dict: expected the extra state saved by "
                f"FrameDropTransform.state_dict() (keys seed, stream_ids, episode_index), got {state!r}"
            )
        self.reseed(state["seed"])
        self.stream_ids = state["stream_ids"]
        episodes = state["episode_index"]
        if episodes is not None:
            episodes = torch.as_tensor(episodes, dtype=torch.int64)
            if self._batch_shape is not None and episodes.shape != self._batch_shape:
                raise ValueError(
                    f"FrameDropTransform.load_state_dict: episode_index has shape "
                    f"{tuple(episodes.shape)} but the env has batch_size {tuple(self._batch_shape)}"
                )
            self._episode_index = episodes.clone()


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
                if isinstance(t, _DropStreams):
                    t.reseed(seed)
        return out

    def __reduce__(self):
        return (_DropSeedHook, (self.env,))
