"""make_defog_buffer: a TorchRL replay buffer that serves frame-dropped context windows."""
from __future__ import annotations

import warnings
from typing import Mapping, Optional, Sequence

from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import TensorDictReplayBuffer
from torchrl.data.replay_buffers.writers import ImmutableDatasetWriter

from ..drop import DropProcess
from .sampler import MASK_KEY, FrameDropSampler
from .storage import FrameDropStorage
from .trajectories import DONE_KEYS, TrajectoryIndex, add_trajectory_keys, check_flat_data

__all__ = ["make_defog_buffer", "make_transition_buffer"]


class OfflineDatasetWriter(ImmutableDatasetWriter):
    """TorchRL's ``ImmutableDatasetWriter`` with a refusal that says why: the buffer of
    :func:`make_defog_buffer` is the offline dataset, read-only by design (its drop mask and
    trajectory index cover the dataset as it is), and online data goes to
    :class:`~torchrl_defog.data.trajectory_buffer.TrajectoryReplayBuffer`."""

    WRITING_ERR = (
        "make_defog_buffer's buffer is the offline dataset and read-only by design (its drop mask and "
        "trajectory index cover the dataset as loaded), so it cannot take collected data (as TorchRL's "
        "ReplayBufferTrainer extends its buffer); for online data use "
        "torchrl_defog.data.trajectory_buffer.TrajectoryReplayBuffer, which ReplayBufferTrainer extends with a "
        "collector's batches and which samples the same frame-dropped windows"
    )


def make_defog_buffer(
    data: TensorDictBase,
    *,
    context_len: int,
    batch_size: int,
    drop_rate=None,
    process: Optional[DropProcess] = None,
    update_interval: Optional[int] = 500,
    fixed_mask: bool = False,
    length_weighted: bool = True,
    seed: Optional[int] = None,
    placeholder: str = "last",
    noise_scale: float = 1.0,
    predictor=None,
    drop_action: bool = False,
    drop_next: bool = False,
    observation_keys: Sequence[NestedKey] = ("observation",),
    traj_key: Optional[NestedKey] = "episode",
    end_keys: Sequence[NestedKey] = DONE_KEYS,
    mask_key: NestedKey = MASK_KEY,
    keys: Optional[Mapping[str, NestedKey]] = None,
    transform=None,
    prefetch: Optional[int] = None,
    device=None,
    _transitions: bool = False,
    max_delay: int = 0,
    delay_probs: Optional[Sequence[float]] = None,
) -> TensorDictReplayBuffer:
    """Build a replay buffer of frame-dropped ``[batch_size, context_len]`` windows over ``data``.

    The buffer is a plain :class:`~torchrl.data.TensorDictReplayBuffer` with a
    :class:`~torchrl_defog.data.FrameDropSampler` (windows, drop mask, spans, schedule; reach it
    as ``rb.sampler``), a :class:`~torchrl_defog.data.FrameDropStorage` (reads the dropped frames;
    ``rb.storage``) and an :class:`OfflineDatasetWriter` (the dataset is read-only: ``extend``,
    as TorchRL's ``ReplayBufferTrainer`` calls it, raises one line naming
    :class:`~torchrl_defog.data.trajectory_buffer.TrajectoryReplayBuffer` for online data). Each
    ``rb.sample()`` gives a TensorDict ``[batch_size, context_len]`` with:

    - ``"observation"``, ``"return_to_go"``: the values stored at ``index - drop_span``;
    - ``"action"``, ``"timestep"``, ``"episode"``, ``("next", ...)`` (reward, done flags, next
      observation): the true values (see ``drop_action`` / ``drop_next``);
    - ``"drop_span"`` int64 ``[B, K, 1]``, ``"frame_dropped"`` bool ``[B, K, 1]``;
    - ``"index"`` int64 ``[B, K]``: the true flat index;
    - ``mask_key`` (``("collector", "mask")``) bool ``[B, K]``: the real steps. Windows are
      right-padded with zeros (``drop_span`` 0, ``index`` repeating the window's last step);
      TorchRL losses such as ``DTLoss`` / ``OnlineDTLoss`` leave padding out through their
      default ``loss_mask_key="auto"``.

    All of these but ``"index"`` (the buffer's own, written after the transforms) are in the
    data before ``transform`` runs, so e.g. TorchRL's sota ``dt.py`` ``RenameTransform`` to
    ``"observation_cat"``, ... renames ``"drop_span"`` to ``"drop_span_cat"`` with no stray
    ``"drop_span"`` left. Or name the entries directly, TorchRL-style: ``keys={"drop_span":
    "drop_span_cat", "observation": "observation_cat", ...}`` here, or
    ``rb.sampler.set_keys(...)`` later (accepted: ``drop_span``, ``frame_dropped``, ``mask``,
    ``observation``, ``return_to_go``, ``action``; ``rb.sampler.tensor_keys`` holds them).

    Args:
        data (TensorDictBase): a flat TED dataset ``[N]`` with ``"observation"``, ``"action"``,
            ``"episode"`` (or done flags), ``("next", "reward")``, ...; ``"timestep"`` and
            ``"return_to_go"`` are computed from the trajectories and rewards when missing.

    Keyword Args:
        context_len (int): ``K``, steps per window.
        batch_size (int): windows per batch.
        drop_rate, process, update_interval, fixed_mask, length_weighted, seed, traj_key,
            end_keys, mask_key, keys: see :class:`~torchrl_defog.data.FrameDropSampler`. With neither
            ``drop_rate`` nor ``process`` nothing is dropped (a plain Decision Transformer buffer).
        placeholder, noise_scale, predictor, drop_action, drop_next, observation_keys: see
            :class:`~torchrl_defog.data.FrameDropStorage` (``placeholder="predicted",
            predictor=DynamicsModel(...)`` fills the dropped frames with the model's rollouts
            through the dataset's actions, recomputed at each mask re-draw).
        transform: a replay-buffer transform, run on every sample (it sees the dropped frames,
            ``drop_span`` and the mask).
        prefetch (int, optional): batches to prepare in background threads.
        max_delay, delay_probs: train-time frame delays (see
            :class:`~torchrl_defog.data.FrameDropSampler`); 0 (default) for none.
        device: where the dataset, the drop mask and the sampling live (default CPU): on an
            accelerator, batches are drawn and read there with no host copies.

    Between training stages, change the rate without rebuilding:
    ``rb.sampler.set_drop_rate(0.9)``, ``rb.sampler.set_process(MarkovDrop(0.2, 0.9))``,
    ``rb.sampler.set_update_interval(100)``, ``rb.storage.set_placeholder("zeros")``.
    ``rb.state_dict()`` / ``rb.dumps(path)`` save the sampler's mask, generator and counters too.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_defog.data import make_defog_buffer
        >>> n = 200
        >>> data = TensorDict({
        ...     "observation": torch.randn(n, 11),
        ...     "action": torch.rand(n, 3) * 2 - 1,
        ...     "episode": torch.arange(n) // 50,
        ...     ("next", "observation"): torch.randn(n, 11),
        ...     ("next", "reward"): torch.ones(n, 1),
        ...     ("next", "done"): (torch.arange(n) % 50 == 49).unsqueeze(-1),
        ... }, [n])
        >>> rb = make_defog_buffer(data, context_len=20, batch_size=8, drop_rate=0.8, seed=0)
        >>> batch = rb.sample()
        >>> batch.shape, batch["drop_span"].shape, batch["collector", "mask"].shape
        (torch.Size([8, 20]), torch.Size([8, 20, 1]), torch.Size([8, 20]))
        >>> rb.sampler.set_drop_rate(0.9)  # e.g. the freeze-trunk stage
        >>> round(rb.sample() is not None and rb.sampler.process.drop_rate, 2)
        0.9

        Entry names as TorchRL's sota ``dt.py`` gives them, for its ``DTLoss`` set-up:

        >>> rb = make_defog_buffer(data, context_len=20, batch_size=8, drop_rate=0.8, seed=0,
        ...                        keys={
        ...     "observation": "observation_cat", "action": "action_cat",
        ...     "return_to_go": "return_to_go_cat", "drop_span": "drop_span_cat"})
        >>> batch = rb.sample()
        >>> sorted(k for k in batch.keys() if k.endswith("_cat"))
        ['action_cat', 'drop_span_cat', 'observation_cat', 'return_to_go_cat']
        >>> [k for k in ("observation", "action", "return_to_go",
        ...              "drop_span") if k in batch.keys()]
        []
    """
    check_flat_data(data)
    if context_len == 1 and not drop_next and not _transitions and (drop_rate or process is not None):
        warnings.warn(
            "make_defog_buffer(context_len=1, drop_next=False): one-step windows whose "
            "'observation' is the held frame but whose ('next', 'observation') is the true next "
            "frame. For a transition loss (IQL, CQL, TD3+BC) use make_transition_buffer(...) "
            "(or drop_next=True), which gives both ends of a transition as the agent sees them.",
            stacklevel=2,
        )
    sampler = FrameDropSampler(
        context_len,
        drop_rate=drop_rate,
        process=process,
        update_interval=update_interval,
        fixed_mask=fixed_mask,
        length_weighted=length_weighted,
        traj_key=traj_key,
        end_keys=end_keys,
        mask_key=mask_key,
        keys=keys,
        seed=seed,
        transitions=_transitions,
        device=device,
        max_delay=max_delay,
        delay_probs=delay_probs,
    )
    index = TrajectoryIndex.from_data(data, traj_key, end_keys)
    data = add_trajectory_keys(data, traj_key=traj_key, end_keys=end_keys, index=index)
    storage = FrameDropStorage(
        data,
        observation_keys=observation_keys,
        placeholder=placeholder,
        noise_scale=noise_scale,
        predictor=predictor,
        drop_action=drop_action,
        drop_next=drop_next,
        device="cpu" if device is None else device,
    )
    sampler.prepare(storage)  # trajectory boundaries once, and bad context_len fails here
    return TensorDictReplayBuffer(
        storage=storage,
        sampler=sampler,
        writer=OfflineDatasetWriter(),
        batch_size=batch_size,
        transform=transform,
        prefetch=prefetch,
    )


def make_transition_buffer(data: TensorDictBase, *, batch_size: int, **kwargs) -> TensorDictReplayBuffer:
    """A replay buffer of frame-dropped *transitions* ``[batch_size]`` for transition losses.

    The agent-view transition of the paper's masked-data baselines (TD3+BC masked, Appendix
    C.1), ready for TorchRL's ``TD3BCLoss``, ``IQLLoss``, ``CQLLoss``, ...: under one drop mask
    over the dataset (trajectory starts kept, re-drawn every ``update_interval`` batches),

    - ``"observation"`` is the frame the agent holds at step ``i`` (the one stored at
      ``i - drop_span``), ``"drop_span"`` / ``"frame_dropped"`` its span and flag;
    - ``("next", "observation")`` is the frame it holds at step ``i + 1``: the true next frame
      when that one is delivered, else the held frame again (a trajectory's final next frame
      counts as delivered), with ``("next", "drop_span")`` / ``("next", "frame_dropped")``;
    - ``"action"``, ``("next", "reward")`` and the done flags are true.

    So the ``"observation"`` of transition ``i + 1`` and the ``("next", "observation")`` of
    transition ``i`` are the same frame, as in the lossy env. It is
    :func:`make_defog_buffer` with ``context_len=1`` and ``drop_next=True``, sampling ``[B]``
    transitions instead of ``[B, 1]`` windows. (Plain ``make_defog_buffer(context_len=1)``
    keeps the true next frame: a stale observation paired with a true next one, which is not
    what any agent sees; it warns.) Keyword arguments are those of :func:`make_defog_buffer`
    (``drop_rate``, ``process``, ``update_interval``, ``seed``, ``placeholder``, ...) except
    ``context_len``, ``drop_next`` and ``drop_action``, which are fixed.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_defog.data import make_transition_buffer
        >>> n = 200
        >>> data = TensorDict({
        ...     "observation": torch.arange(n, dtype=torch.float32).unsqueeze(-1),
        ...     "action": torch.zeros(n, 3),
        ...     "episode": torch.arange(n) // 50,
        ...     ("next", "observation"): torch.arange(1, n + 1,
        ...                                           dtype=torch.float32).unsqueeze(-1),
        ...     ("next", "reward"): torch.ones(n, 1),
        ...     ("next", "done"): (torch.arange(n) % 50 == 49).unsqueeze(-1),
        ... }, [n])
        >>> rb = make_transition_buffer(data, batch_size=64, drop_rate=0.5, seed=0)
        >>> batch = rb.sample()
        >>> batch.shape, batch["observation"].shape, batch["next", "drop_span"].shape
        (torch.Size([64]), torch.Size([64, 1]), torch.Size([64, 1]))
        >>> # both ends are held frames: observation i - k, next observation i + 1 - k'
        >>> i = batch["index"].unsqueeze(-1).float()
        >>> bool((batch["observation"] == i - batch["drop_span"]).all())
        True
        >>> bool((batch["next", "observation"] == i + 1 - batch["next", "drop_span"]).all())
        True
    """
    fixed = sorted({"context_len", "drop_next", "drop_action", "_transitions"} & set(kwargs))
    if fixed:
        raise TypeError(
            f"make_transition_buffer: {fixed} cannot be set (transitions are one-step windows with "
            "drop_next=True); use make_defog_buffer for other layouts"
        )
    return make_defog_buffer(data, context_len=1, batch_size=batch_size, drop_next=True, _transitions=True, **kwargs)
