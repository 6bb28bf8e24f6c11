"""FrameDropSampler: context windows over an offline dataset under a train-time drop mask."""
from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, Optional, Sequence

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data.replay_buffers.samplers import Sampler
from torchrl.data.replay_buffers.storages import Storage, TensorStorage

from ..drop import (
    DropProcess,
    drop_process_from_state,
    drop_process_to_state,
    drop_schedule,
    drop_schedule_from_state,
    drop_schedule_to_state,
)
from .mask import MASK_KEY, DropState, FrameDropWindow, SampleKeys, delay_distribution
from .storage import FrameDropStorage
from .trajectories import DONE_KEYS, TrajectoryIndex

__all__ = ["FrameDropSampler", "MASK_KEY"]

_STATE_FILE = "frame_drop_sampler.pt"


class FrameDropSampler(Sampler):
    """Samples ``[batch, context_len]`` windows and owns DeFog's train-time drop mask.

    The paper's train-time frame dropping (section 3.2.2, Algorithm 1): one drop draw per
    transition over the *whole* dataset (trajectory starts always kept), re-drawn every
    ``update_interval`` sampled batches. The drop span of transition ``i`` is ``i`` minus the
    index of the last kept transition at or before it, never crossing a trajectory start; the
    model sees the observation and return-to-go stored at ``i - drop_span[i]``, while actions,
    timesteps and targets stay true.

    How the pieces fit. This sampler does all of the index arithmetic: it picks windows, keeps
    the mask and spans as ``[N]`` tensors (in its :class:`~torchrl_defog.data.DropState`,
    ``sampler.drop_state``, which the storage reads), and for each batch returns the true flat indices
    ``[B, K]`` (padded steps repeat the window's last step, so any storage can be read there).
    A TorchRL buffer writes the sampler's info into the sample *after* its transforms, so the
    reading itself is left to :class:`~torchrl_defog.data.FrameDropStorage`: the sampler hands it
    the window it just drew, and the storage gathers every key once, the dropped keys at the
    shifted index, zeroes the padding and writes the validity mask (bool ``[B, K]``), the drop
    span (int64 ``[B, K, 1]``, 0 at padding) and the dropped flag into the data before any
    transform runs; the info then holds none of them (the buffer adds its own ``"index"``), so a
    transform such as ``RenameTransform`` renames them for good.
    :func:`~torchrl_defog.data.make_defog_buffer` wires the two into a
    :class:`~torchrl.data.TensorDictReplayBuffer`. With a plain ``TensorStorage`` the sampler
    still works and reports mask and spans in its info (written after the transforms), but
    observations are not replaced.

    Keys. The sample's entry names are TorchRL-style configurable keys: ``sampler.tensor_keys``
    (a :class:`~torchrl_defog.data.SampleKeys`, the sampler's ``_AcceptedKeys``) holds
    ``drop_span``, ``frame_dropped``, ``mask``, ``observation``, ``return_to_go`` and ``action``,
    changed with :meth:`set_keys` (or ``keys={...}`` here and in
    :func:`~torchrl_defog.data.make_defog_buffer`) so the outputs are named directly, e.g. as
    TorchRL's sota ``dt.py`` names them (``"observation_cat"``, ...).

    Windows. A window is anchored at its last valid step ``e``: it covers
    ``[max(trajectory start, e - K + 1), e]`` and is right-padded to ``K`` steps. ``e`` is drawn
    uniformly over all transitions (trajectories in proportion to their length, the authors'
    choice; ``length_weighted=True``) or uniformly within a uniformly drawn trajectory
    (``length_weighted=False``, TorchRL's ``SliceSampler`` choice). So every transition,
    including a trajectory's last one, ends a window as often as any other, and a window ending at
    step ``t`` of its trajectory holds exactly the context a policy has at step ``t`` of an
    episode (padding only happens for the first ``K - 1`` steps of a trajectory). The authors'
    code instead never samples a trajectory's last step when it is longer than ``K``.

    Args:
        context_len (int): ``K``, the number of steps of a window.

    Keyword Args:
        drop_rate (float, DropProcess or schedule, optional): the drop rate of a
            :class:`~torchrl_defog.BernoulliDrop`, a drop process, or a schedule such as
            :class:`~torchrl_defog.LinearDropRate` (a callable ``n_draws -> DropProcess``,
            advanced at every mask draw). Defaults to no dropping (rate 0).
        process (DropProcess, optional): a drop process (e.g. ``MarkovDrop(0.2, 0.9)``);
            exclusive with ``drop_rate``.
        update_interval (int or None): re-draw the mask every this many sampled batches
            (paper 100, authors' code 500). ``None`` draws it once (fixed mask).
        fixed_mask (bool): never re-draw the mask after the first draw (the paper's
            "fixed mask" ablation); same as ``update_interval=None``. Defaults to ``False``.
        length_weighted (bool): draw trajectories in proportion to their length (default) or
            uniformly.
        traj_key (NestedKey): the trajectory id entry of the storage. Defaults to ``"episode"``.
        end_keys (sequence of NestedKey): done flags used when ``traj_key`` is absent.
        mask_key (NestedKey): where the validity mask goes. Defaults to
            ``("collector", "mask")``, which TorchRL losses pick up with ``loss_mask_key="auto"``.
            Same as ``keys={"mask": ...}``.
        keys (mapping, optional): names of the sample's entries, as :meth:`set_keys` takes them
            (applied after ``mask_key``). Defaults to the names above.
        seed (int, optional): seeds the sampler's own ``torch.Generator`` (windows, masks and
            placeholder noise all come from it; the global RNG is never touched after
            construction). ``None`` draws a seed from the global torch RNG. A generator given to
            the replay buffer (``TensorDictReplayBuffer(..., generator=g)`` or
            ``rb.set_rng(g)``, as TorchRL's samplers take it) replaces the sampler's own from
            then on: ``g``'s state decides the windows and masks, and ``state_dict`` saves it.
        device: where the sampler's tensors and its generator live (default CPU).
        transitions (bool): return ``[batch]`` transitions instead of ``[batch, 1]`` windows
            (needs ``context_len=1``; the mask is then all true). For transition losses, see
            :func:`~torchrl_defog.data.make_transition_buffer`.
        max_delay (int): train-time frame delays: with each mask draw, every kept frame also
            gets a delay in ``0..max_delay`` (``delay_probs``, uniform by default) and the model
            sees, at step ``i``, the newest frame arrived by then, read ``span`` steps back
            (a frame ``d`` steps late is a span of ``d``, as in
            :class:`~torchrl_defog.envs.FrameDelayTransform`). Defaults to 0 (no delays; the
            generator draws nothing extra).
        delay_probs (sequence of float, optional): probability of each delay ``0..max_delay``.

    The batch size given to :meth:`sample` (and to the replay buffer) is the number of windows.
    The re-draw cadence counts batches *drawn*: with a prefetching buffer a batch handed out just
    after a re-draw may have been drawn (consistently) under the previous mask.
    Tensors (trajectory index, mask, spans, the generator) live on ``device`` (default CPU);
    with a storage on the same device (``make_defog_buffer(..., device=...)``) windows, reads
    and mask re-draws are tensor ops there, with no per-batch host copies.
    The sampler's state (mask, generator, counters and drop schedule) is saved by
    :meth:`state_dict` / :meth:`dumps`, and so by the replay buffer's own methods.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import TensorDictReplayBuffer
        >>> from torchrl_defog.data import FrameDropSampler, FrameDropStorage
        >>> n = 100
        >>> data = TensorDict({
        ...     "observation": torch.arange(n, dtype=torch.float32).unsqueeze(-1),
        ...     "return_to_go": torch.zeros(n, 1),
        ...     "action": torch.zeros(n, 2),
        ...     "episode": torch.arange(n) // 25,
        ... }, [n])
        >>> sampler = FrameDropSampler(8, drop_rate=0.5, update_interval=10, seed=0)
        >>> rb = TensorDictReplayBuffer(storage=FrameDropStorage(data), sampler=sampler,
        ...                             batch_size=4)
        >>> batch = rb.sample()
        >>> batch.shape
        torch.Size([4, 8])
        >>> valid = batch["collector", "mask"]
        >>> obs = batch["observation"].squeeze(-1).long()
        >>> expected = batch["index"] - batch["drop_span"].squeeze(-1)
        >>> bool((obs[valid] == expected[valid]).all())
        True
        >>> sampler.set_keys(drop_span="drop_span_cat", observation="observation_cat")
        >>> batch = rb.sample()
        >>> keys = batch.keys()
        >>> "drop_span_cat" in keys, "drop_span" in keys, batch["observation_cat"].shape
        (True, False, torch.Size([4, 8, 1]))
    """

    _AcceptedKeys = SampleKeys  # TorchRL's convention: the configurable entry names
    default_keys = SampleKeys
    requires_shared_state = True  # the drop mask and the update counter change as it samples

    def __init__(
        self,
        context_len: int,
        *,
        drop_rate=None,
        process: Optional[DropProcess] = None,
        update_interval: Optional[int] = 500,
        fixed_mask: bool = False,
        length_weighted: bool = True,
        traj_key: Optional[NestedKey] = "episode",
        end_keys: Sequence[NestedKey] = DONE_KEYS,
        mask_key: NestedKey = MASK_KEY,
        seed: Optional[int] = None,
        transitions: bool = False,
        device=None,
        max_delay: int = 0,
        delay_probs: Optional[Sequence[float]] = None,
        keys: Optional[Mapping[str, NestedKey]] = None,
    ):
        self.max_delay, self.delay_probs = delay_distribution(max_delay, delay_probs)
        #: the mask, spans, delays, boundaries, noise seed and entry names: updated here (in
        #: place), read by the storage
        self.drop_state = DropState(mask_key)
        if keys is not None:
            self.set_keys(**keys)
        if isinstance(context_len, bool) or not isinstance(context_len, int) or context_len < 1:
            raise ValueError(f"context_len must be an integer >= 1, got {context_len!r}")
        if transitions and context_len != 1:
            raise ValueError(
                f"transitions=True samples single transitions [batch]; it needs context_len=1, got {context_len!r}"
            )
        self.context_len = context_len
        self.transitions = bool(transitions)
        self.length_weighted = bool(length_weighted)
        self.traj_key = traj_key
        self.end_keys = tuple(end_keys)
        self.set_update_interval(None if fixed_mask else update_interval)
        self._schedule = drop_schedule(drop_rate, process)
        if seed is None:
            seed = int(torch.randint(0, 2**62, ()).item())
        self.seed = int(seed)
        self.device = torch.device("cpu" if device is None else device)
        self.generator = torch.Generator(device=self.device).manual_seed(self.seed)
        self._process: Optional[DropProcess] = None
        self._num_draws = 0  # masks drawn so far
        self._schedule_step = 0  # draws since the schedule was (re)set
        self._since_draw = 0  # batches sampled since the last draw
        self._num_batches = 0  # batches sampled in total
        self._force_redraw = False

    @property
    def _rng(self) -> torch.Generator:
        # TorchRL's replay buffers hand their generator to the sampler as ``sampler._rng``
        return self.generator

    @_rng.setter
    def _rng(self, generator: Optional[torch.Generator]) -> None:
        if generator is None:  # the buffer has none (its default): keep the sampler's own
            return
        if not isinstance(generator, torch.Generator):
            raise TypeError(f"the replay buffer's generator must be a torch.Generator, got {type(generator).__name__}")
        if generator.device.type != self.device.type:
            raise ValueError(
                f"FrameDropSampler draws on {self.device}; got a generator on {generator.device} "
                f"(give the replay buffer a torch.Generator(device={str(self.device)!r}))"
            )
        self.generator = generator

    # -- configuration between training stages ------------------------------------------
    def set_update_interval(self, update_interval: Optional[int]) -> None:
        """Re-draw every ``update_interval`` batches from now on (``None``: fixed mask)."""
        if update_interval is not None and (
            isinstance(update_interval, bool) or not isinstance(update_interval, int) or update_interval < 1
        ):
            raise ValueError(f"update_interval must be an integer >= 1 or None, got {update_interval!r}")
        self.update_interval = update_interval

    def set_process(self, process: DropProcess) -> None:
        """Use ``process`` from now on; the next sampled batch uses a freshly drawn mask."""
        self.set_drop_rate(process=process)

    def set_drop_rate(self, drop_rate=None, *, process: Optional[DropProcess] = None) -> None:
        """Change the drop rate, process or schedule (as in the constructor) without rebuilding.

        A schedule restarts from its first value. The mask is re-drawn on the next sample.
        """
        self._schedule = drop_schedule(drop_rate, process)
        self._schedule_step = 0
        self.request_redraw()

    def set_keys(self, **kwargs: Optional[NestedKey]) -> None:
        """Name the sample's entries, as TorchRL's losses take ``set_keys`` (``None``: default).

        Accepted keys (:class:`~torchrl_defog.data.SampleKeys`): ``drop_span``,
        ``frame_dropped``, ``mask``, ``observation``, ``return_to_go``, ``action``. The
        storage writes them before the replay buffer's transforms run; a batch already
        prefetched keeps the names it was read with. The sampler's state is not affected.

        Examples:
            >>> import torch
            >>> from tensordict import TensorDict
            >>> from torchrl_defog.data import make_defog_buffer
            >>> data = TensorDict({"observation": torch.randn(40, 3), "action": torch.zeros(40, 2),
            ...     "episode": torch.arange(40) // 20, ("next", "reward"): torch.ones(40, 1)}, [40])
            >>> rb = make_defog_buffer(data, context_len=5, batch_size=2, drop_rate=0.5, seed=0)
            >>> rb.sampler.set_keys(mask="mask", return_to_go="return_to_go_cat")
            >>> sorted(k for k in rb.sample().keys() if k in ("mask", "collector",
            ...                                               "return_to_go_cat"))
            ['mask', 'return_to_go_cat']
            >>> rb.sampler.set_keys(mask=None)  # back to ("collector", "mask")
            >>> rb.sampler.tensor_keys.mask
            ('collector', 'mask')
        """
        self.tensor_keys.set(**kwargs)

    @property
    def tensor_keys(self) -> SampleKeys:
        """The names of the sample's entries (see :meth:`set_keys`)."""
        return self.drop_state.keys

    def request_redraw(self) -> None:
        """Draw a new mask before the next batch (the update counter restarts there)."""
        self._force_redraw = True

    # -- read-only views -----------------------------------------------------------------
    @property
    def process(self) -> Optional[DropProcess]:
        """The drop process of the current mask (``None`` before the first draw)."""
        return self._process

    @property
    def mask_key(self) -> NestedKey:
        """Where the validity mask goes."""
        return self.drop_state.mask_key

    @mask_key.setter
    def mask_key(self, mask_key: NestedKey) -> None:
        self.set_keys(mask=mask_key)

    @property
    def drop_mask(self) -> Optional[torch.Tensor]:
        """bool ``[N]``: True where a transition is dropped under the current mask."""
        return self.drop_state.dropped

    @property
    def drop_span(self) -> Optional[torch.Tensor]:
        """int64 ``[N]``: the drop span of every transition under the current mask."""
        return self.drop_state.span

    @property
    def _delay(self) -> Optional[torch.Tensor]:
        """int64 ``[N]``: the train-time frame delays drawn with the mask (``max_delay > 0``)."""
        return self.drop_state.delay

    @property
    def trajectories(self) -> Optional[TrajectoryIndex]:
        return self.drop_state.trajectories

    @property
    def num_draws(self) -> int:
        """Number of masks drawn so far."""
        return self._num_draws

    @property
    def num_batches(self) -> int:
        """Number of batches sampled so far."""
        return self._num_batches

    @property
    def noise_seed(self) -> int:
        """Seed of the placeholder noise of the current mask (drawn with it)."""
        return self.drop_state.noise_seed

    # -- sampling ------------------------------------------------------------------------
    def prepare(self, storage: Storage) -> TrajectoryIndex:
        """Compute (once) the trajectory boundaries of ``storage`` and check ``context_len``."""
        n = len(storage)
        if self.trajectories is not None and self.trajectories.num_transitions == n:
            return self.trajectories
        data = _stored_data(storage)
        if n == 0:
            raise RuntimeError("FrameDropSampler cannot sample from an empty storage")
        traj = TrajectoryIndex.from_data(data, self.traj_key, self.end_keys).to(self.device)
        if self.context_len > traj.max_length:
            raise ValueError(
                f"context_len={self.context_len} is longer than every trajectory of the data "
                f"(longest: {traj.max_length} steps over {traj.num_trajectories} trajectories)"
            )
        self.drop_state.attach(traj)
        return traj

    def set_drop_mask(self, dropped: torch.Tensor) -> None:
        """Use a given mask (bool ``[N]``) until the next re-draw; trajectory starts stay kept."""
        if self.trajectories is None:
            raise RuntimeError("call prepare(storage) (or sample once) before set_drop_mask()")
        self.drop_state.set_mask(torch.as_tensor(dropped).to(self.device))

    def _needs_draw(self) -> bool:
        return (
            self.drop_state.dropped is None
            or self._force_redraw
            or (self.update_interval is not None and self._since_draw >= self.update_interval)
        )

    def draw_mask(self) -> None:
        """Draw a new drop mask now (the update counter restarts); needs :meth:`prepare` first."""
        if self.trajectories is None:
            raise RuntimeError("call prepare(storage) (or sample once) before draw_mask()")
        process = self._schedule(self._schedule_step)
        self.drop_state.draw(process, self.generator, self.device, self.delay_probs if self.max_delay > 0 else None)
        self._process = process
        self._num_draws += 1
        self._schedule_step += 1
        self._since_draw = 0
        self._force_redraw = False

    def sample(self, storage: Storage, batch_size: int) -> tuple[torch.Tensor, dict]:
        if isinstance(batch_size, bool) or int(batch_size) < 1:
            raise ValueError(f"batch_size (number of windows) must be >= 1, got {batch_size!r}")
        traj = self.prepare(storage)
        if self._needs_draw():
            self.draw_mask()
        index, mask = traj.windows(self.context_len, int(batch_size), self.generator, self.device, self.length_weighted)
        if self.transitions:  # [B, 1] one-step windows as [B] transitions
            index, mask = index[:, 0], mask[:, 0]
        window = self.drop_state.window(index, mask)
        self._since_draw += 1
        self._num_batches += 1
        if isinstance(storage, FrameDropStorage):  # it writes mask and spans before the transforms
            storage._pending = window
            return index, {}
        keys = self.tensor_keys
        return index, {keys.mask: mask, keys.drop_span: window.drop_span.unsqueeze(-1)}

    def window_for(self, index: torch.Tensor) -> Optional[FrameDropWindow]:
        """The frame-drop reading of arbitrary true indices (all treated as valid)."""
        return self.drop_state.window_for(index)

    # -- Sampler contract ----------------------------------------------------------------
    def extend(self, index: torch.Tensor) -> None:
        self.drop_state.trajectories = None  # recomputed (and the mask re-drawn) at the next sample

    def add(self, index: int) -> None:
        self.drop_state.trajectories = None

    def _empty(self):
        self.drop_state.clear()

    def state_dict(self) -> dict[str, Any]:
        return {
            "drop_mask": None if self.drop_mask is None else self.drop_mask.clone(),
            "delay": None if self._delay is None else self._delay.clone(),
            "generator_state": self.generator.get_state(),
            "seed": self.seed,
            "noise_seed": self.noise_seed,
            "num_draws": self._num_draws,
            "schedule_step": self._schedule_step,
            "since_draw": self._since_draw,
            "num_batches": self._num_batches,
            "force_redraw": self._force_redraw,
            "update_interval": self.update_interval,
            "process": drop_process_to_state(self._process),
            "schedule": drop_schedule_to_state(self._schedule),
        }

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        try:
            self.generator.set_state(state_dict["generator_state"].cpu())
        except RuntimeError as err:
            raise ValueError(
                f"FrameDropSampler.load_state_dict: the saved generator state does not fit this "
                f"sampler's generator on {self.device} (was it saved on another device type? "
                f"resume on the device the run started on): {err}"
            ) from None
        self.seed = int(state_dict["seed"])
        self.drop_state.load(state_dict["drop_mask"], state_dict.get("delay"), state_dict["noise_seed"], self.device)
        self._num_draws = int(state_dict["num_draws"])
        self._schedule_step = int(state_dict["schedule_step"])
        self._since_draw = int(state_dict["since_draw"])
        self._num_batches = int(state_dict["num_batches"])
        self._force_redraw = bool(state_dict["force_redraw"])
        self.update_interval = state_dict["update_interval"]
        self._process = drop_process_from_state(state_dict["process"])
        schedule = drop_schedule_from_state(state_dict["schedule"])
        if schedule is not None:  # a custom callable schedule is not saved: keep the current one
            self._schedule = schedule

    def dumps(self, path):
        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        torch.save(self.state_dict(), path / _STATE_FILE)

    def loads(self, path):
        self.load_state_dict(torch.load(Path(path) / _STATE_FILE, weights_only=True))

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(context_len={self.context_len}, process={self._process or self._schedule}, "
            f"update_interval={self.update_interval}, length_weighted={self.length_weighted}, "
            f"num_draws={self._num_draws}, num_batches={self._num_batches})"
        )


def _stored_data(storage: Storage):
    data = getattr(storage, "_storage", None)
    if not isinstance(storage, TensorStorage) or not isinstance(data, TensorDictBase):
        raise TypeError(
            f"FrameDropSampler needs a TensorStorage holding a TensorDict (e.g. FrameDropStorage), "
            f"got {type(storage).__name__}"
        )
    if len(storage) != data.shape[0]:
        data = data[: len(storage)]
    return data

