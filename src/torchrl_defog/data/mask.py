"""DropState: the train-time drop mask over a flat dataset, and the reads it implies.

One object holds what a frame-dropped read of the dataset depends on: the trajectory boundaries,
the drop mask, the drop spans (with train-time delays: the age of the newest arrived frame), the
seed of the placeholder noise and the names the sampled entries go to (:class:`SampleKeys`).
:class:`~torchrl_defog.data.FrameDropSampler` owns one and updates it (mask draws, loads,
trajectory boundaries); :class:`~torchrl_defog.data.FrameDropStorage` only reads it, through the
:class:`FrameDropWindow` batches it is handed, so the storage needs nothing of the sampler.
"""
from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Optional

import torch
from tensordict.utils import NestedKey, unravel_key

from ..drop import DropProcess, arrival_spans, drop_spans
from .trajectories import TrajectoryIndex

__all__ = ["DropState", "FrameDropWindow", "SampleKeys", "MASK_KEY", "delay_distribution"]

#: Where the validity mask of padded windows goes: the entry that TorchRL losses read with
#: ``loss_mask_key="auto"`` (and that :class:`~torchrl.data.SliceSampler` writes).
MASK_KEY = ("collector", "mask")

#: The :class:`SampleKeys` fields that rename an entry the storage reads from the dataset.
RENAMED_ENTRIES = ("observation", "return_to_go", "action")


@dataclass
class SampleKeys:
    """The names of the entries a frame-dropped sample is given (TorchRL's ``_AcceptedKeys``).

    :class:`~torchrl_defog.data.FrameDropSampler` keeps one as ``sampler.tensor_keys`` (its
    ``_AcceptedKeys``), changed with ``sampler.set_keys(...)`` or
    ``make_defog_buffer(..., keys={...})``; :class:`~torchrl_defog.data.FrameDropStorage` writes
    its entries under these names before the replay buffer's transforms run.

    Attributes:
        drop_span (NestedKey): int64 ``[..., 1]`` drop spans. Defaults to ``"drop_span"``.
        frame_dropped (NestedKey): bool ``[..., 1]`` dropped flags. Defaults to ``"frame_dropped"``.
        mask (NestedKey): bool validity mask of the padded windows. Defaults to
            ``("collector", "mask")``, which TorchRL losses read with ``loss_mask_key="auto"``
            (point a loss elsewhere with ``loss.loss_mask_key = ...``).
        observation (NestedKey): the name of the sample's ``"observation"`` entry (the dropped
            view). Defaults to ``"observation"``.
        return_to_go (NestedKey): the name of the sample's ``"return_to_go"`` entry (the
            dropped view). Defaults to ``"return_to_go"``.
        action (NestedKey): the name of the sample's ``"action"`` entry (the true action, or
            the held one with ``drop_action=True``). Defaults to ``"action"``.

    ``drop_span`` / ``frame_dropped`` also name the ``("next", ...)`` entries of ``drop_next``,
    and ``observation`` / ``return_to_go`` / ``action`` rename ``("next", <default>)`` too
    where the sample has it (as TorchRL's sota ``dt.py`` renames ``("next", "observation")``
    with ``"observation"``).

    Examples:
        >>> from torchrl_defog.data import FrameDropSampler
        >>> keys = FrameDropSampler(4).tensor_keys
        >>> keys.drop_span, keys.mask, keys.observation
        ('drop_span', ('collector', 'mask'), 'observation')
    """

    drop_span: NestedKey = "drop_span"
    frame_dropped: NestedKey = "frame_dropped"
    mask: NestedKey = MASK_KEY
    observation: NestedKey = "observation"
    return_to_go: NestedKey = "return_to_go"
    action: NestedKey = "action"

    def set(self, **kwargs) -> None:
        """Set names in place (``None``: back to the default), as TorchRL's ``set_keys`` does."""
        accepted = [f.name for f in fields(self)]
        unknown = sorted(set(kwargs) - set(accepted))
        if unknown:
            raise ValueError(f"{unknown} are not accepted keys; accepted keys are {accepted}")
        for name, key in kwargs.items():
            key = getattr(type(self), name) if key is None else unravel_key(key)
            setattr(self, name, key)

    def renames(self) -> dict:
        """``{default name: new name}`` of the dataset entries renamed away from their defaults."""
        return {name: getattr(self, name) for name in RENAMED_ENTRIES if getattr(self, name) != name}


def delay_distribution(max_delay: int, delay_probs=None) -> tuple[int, torch.Tensor]:
    """``(max_delay, p)``: the checked largest train-time frame delay and the probabilities of
    delays ``0..max_delay`` (``delay_probs``, normalised; uniform by default)."""
    if isinstance(max_delay, bool) or int(max_delay) != max_delay or max_delay < 0:
        raise ValueError(f"max_delay must be an integer >= 0, got {max_delay!r}")
    max_delay = int(max_delay)
    probs = torch.ones(max_delay + 1) if delay_probs is None else torch.as_tensor(delay_probs, dtype=torch.float32)
    if probs.shape != (max_delay + 1,) or bool((probs < 0).any()) or not float(probs.sum()) > 0:
        raise ValueError(f"delay_probs must be {max_delay + 1} non-negative numbers (delays 0..{max_delay}), "
                         f"got {delay_probs!r}")
    return max_delay, probs / probs.sum()


@dataclass
class FrameDropWindow:
    """One batch of windows drawn by a :class:`FrameDropSampler`, as the storage reads it.

    ``index`` holds the true flat indices (padded steps repeat the window's last step),
    ``read_index = index - drop_span`` where the dropped keys are read, ``drop_span`` is 0 at
    padded steps, and ``mask`` (``None``: all valid) marks the real steps. ``state`` is the
    :class:`DropState` the window was read under (full mask, trajectory starts, noise seed,
    entry names).
    """

    index: torch.Tensor
    read_index: torch.Tensor
    drop_span: torch.Tensor
    mask: Optional[torch.Tensor]
    state: "DropState"


class DropState:
    """The drop mask of a flat dataset of ``N`` transitions, with what reads under it need.

    Attributes:
        keys (SampleKeys): the names of the sampled entries (the sampler's ``tensor_keys``);
            ``mask_key`` is ``keys.mask``, where the validity mask of sampled windows goes.
        trajectories (TrajectoryIndex or None): the boundaries the mask was drawn over.
        dropped (bool ``[N]`` or None): True where a transition is dropped.
        span (int64 ``[N]`` or None): the drop span of every transition (``None`` until the
            boundaries are known, e.g. right after a load).
        delay (int64 ``[N]`` or None): train-time frame delays drawn with the mask.
        noise_seed (int): seed of the placeholder noise, drawn with the mask.

    The object is updated in place (never replaced), so that a storage holding it reads the
    current mask.

    Examples:
        >>> import torch
        >>> from torchrl_defog.data import DropState, TrajectoryIndex
        >>> state = DropState(("collector", "mask"))
        >>> starts = torch.tensor([True, False, False, True, False])
        >>> state.attach(TrajectoryIndex.from_starts(starts))
        >>> state.set_mask(torch.tensor([False, True, True, False, True]))
        >>> state.span.tolist()
        [0, 1, 2, 0, 1]
        >>> window = state.window_for(torch.tensor([2, 4]))
        >>> window.read_index.tolist(), window.drop_span.tolist()
        ([0, 3], [2, 1])
    """

    def __init__(self, mask_key: NestedKey = MASK_KEY, *, keys: Optional[SampleKeys] = None):
        if keys is None:
            keys = SampleKeys()
            keys.set(mask=mask_key)
        self.keys = keys
        self.trajectories: Optional[TrajectoryIndex] = None
        self.dropped: Optional[torch.Tensor] = None
        self.span: Optional[torch.Tensor] = None
        self.delay: Optional[torch.Tensor] = None
        self.noise_seed = 0

    @property
    def mask_key(self) -> NestedKey:
        return self.keys.mask

    @mask_key.setter
    def mask_key(self, mask_key: NestedKey) -> None:
        self.keys.set(mask=mask_key)

    # -- updates (by the sampler) -----------------------------------------------------------
    def attach(self, trajectories: TrajectoryIndex) -> None:
        """Use ``trajectories`` (the storage's boundaries): a mask drawn over other data is
        dropped, a loaded one is checked against them and gets its spans."""
        self.trajectories = trajectories
        n = trajectories.num_transitions
        if self.dropped is not None and self.dropped.numel() != n:
            if self.span is None:  # a loaded mask that does not fit this storage
                raise ValueError(
                    f"the loaded drop mask covers {self.dropped.numel()} transitions but the "
                    f"storage holds {n}: it was saved with another dataset"
                )
            self.dropped = self.span = None  # the data changed: draw a new mask
        if self.dropped is not None:
            self.span = self.spans(self.dropped, trajectories.traj_start)

    def set_mask(self, dropped: torch.Tensor) -> None:
        """Use ``dropped`` (bool ``[N]``, on the boundaries' device) as the mask; trajectory
        starts stay kept."""
        traj_start = self.trajectories.traj_start
        if dropped.dtype != torch.bool or dropped.shape != traj_start.shape:
            raise ValueError(
                f"drop mask must be a bool tensor of shape {tuple(traj_start.shape)}, "
                f"got {dropped.dtype} {tuple(dropped.shape)}"
            )
        self.dropped = dropped & ~traj_start
        self.span = self.spans(self.dropped, traj_start)

    def draw(self, process: DropProcess, generator: torch.Generator, device,
             delay_probs: Optional[torch.Tensor] = None) -> None:
        """Draw a new mask from ``process`` (what the drop-rate schedule returned), then the noise
        seed, then (with ``delay_probs``, the probabilities of delays ``0..max_delay``) a delay
        per frame, all from ``generator``."""
        if not isinstance(process, DropProcess):
            raise TypeError(
                f"the drop-rate schedule must return a DropProcess, got {type(process).__name__}"
            )
        traj_start = self.trajectories.traj_start
        self.dropped = process.sample_mask(traj_start, generator)
        self.noise_seed = int(torch.randint(0, 2**62, (), generator=generator, device=device))
        if delay_probs is not None:  # drawn after the mask: runs without delays are unchanged
            self.delay = torch.multinomial(delay_probs.to(device), traj_start.numel(), replacement=True,
                                           generator=generator)
        self.span = self.spans(self.dropped, traj_start)

    def load(self, dropped: Optional[torch.Tensor], delay: Optional[torch.Tensor], noise_seed: int, device) -> None:
        """Take a saved mask and delays; the spans follow once the boundaries fit them (a mask
        of another size makes the boundaries be recomputed, and checked, at the next sample)."""
        self.delay = None if delay is None else delay.to(device)
        self.dropped = None if dropped is None else dropped.to(device)
        self.span = None
        if self.dropped is not None and self.trajectories is not None:
            if self.dropped.numel() != self.trajectories.num_transitions:
                self.trajectories = None  # checked against the storage at the next sample
            else:
                self.span = self.spans(self.dropped, self.trajectories.traj_start)
        self.noise_seed = int(noise_seed)

    def clear(self) -> None:
        """Forget the boundaries and the mask (the storage was emptied)."""
        self.trajectories = None
        self.dropped = self.span = None

    def spans(self, dropped: torch.Tensor, traj_start: torch.Tensor) -> torch.Tensor:
        """Drop spans, or with delays the age of the newest arrived frame (each kept frame ``j``
        arrives ``delay[j]`` steps late: :func:`~torchrl_defog.drop.arrival_spans`), so a dropped
        step and a late frame share one span and the model reads the state and return-to-go
        ``span`` steps back."""
        if self.delay is None or self.delay.numel() != dropped.numel():
            return drop_spans(dropped, traj_start)
        return arrival_spans(self.delay, traj_start, dropped)

    # -- reads (by the storage) -------------------------------------------------------------
    def window(self, index: torch.Tensor, mask: torch.Tensor) -> FrameDropWindow:
        """The reading of sampled windows: true indices ``index`` and validity ``mask`` (spans
        are 0 at padded steps)."""
        span = self.span[index].masked_fill_(~mask, 0)
        return FrameDropWindow(index=index, read_index=index - span, drop_span=span, mask=mask, state=self)

    def window_for(self, index) -> Optional[FrameDropWindow]:
        """The frame-drop reading of arbitrary true indices (all treated as valid); ``None``
        without spans."""
        if self.span is None:
            return None
        index = torch.as_tensor(index, dtype=torch.long).to(self.span.device)
        span = self.span[index]
        return FrameDropWindow(index=index, read_index=index - span, drop_span=span, mask=None, state=self)

    def next_dropped(self, index: torch.Tensor):
        """``(next index, whether frame index + 1 is dropped)``: a trajectory's last next frame
        (and the dataset's) counts as delivered."""
        n = self.dropped.numel()
        nxt = index + 1
        nxt_c = nxt.clamp_max(n - 1)
        return nxt, (nxt < n) & self.dropped[nxt_c] & ~self.trajectories.traj_start[nxt_c]
