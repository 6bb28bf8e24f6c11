"""TrajectoryReplayBuffer: the Online Decision Transformer's replay of whole trajectories.

ODT (Zheng, Zhang, Grover, ICML 2022) keeps a FIFO of whole trajectories, seeded with the best
offline ones (sorted by return, so the worst seeds leave first), and appends every trajectory
the policy collects online. A collected trajectory's return-to-go is relabelled in hindsight:
the suffix sums of its true rewards, not the exploration target the policy was conditioned on.

Here the FIFO serves the same frame-dropped ``[B, K]`` windows as the offline buffer: a
:class:`~torchrl_defog.data.FrameDropSampler` (one drop mask over the whole buffer, re-drawn
every ``update_interval`` batches and whenever the contents change) over a
:class:`~torchrl_defog.data.FrameDropStorage` of the concatenated trajectories, wired in a
TorchRL :class:`~torchrl.data.TensorDictReplayBuffer`. The sampler object lives as long as the
buffer, so its generator, counters and mask are one state across content changes.
"""
from __future__ import annotations

from typing import List, Optional

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import TensorDictReplayBuffer
from torchrl.data.replay_buffers.writers import ImmutableDatasetWriter

from .sampler import FrameDropSampler
from .storage import FrameDropStorage
from .trajectories import TrajectoryIndex, add_trajectory_keys, check_flat_data

__all__ = ["TrajectoryReplayBuffer", "BUFFER_KEYS", "relabel_return_to_go", "top_trajectories"]

#: What a stored step holds (the keys a Decision Transformer window needs, and the done flags).
BUFFER_KEYS = (
    "observation", "action", "episode", "timestep", "return_to_go",
    ("next", "reward"), ("next", "done"), ("next", "terminated"), ("next", "truncated"),
)


def relabel_return_to_go(traj: TensorDictBase) -> TensorDictBase:
    """``traj`` (one trajectory ``[L]``) with ``"return_to_go"`` recomputed from its true rewards
    (undiscounted suffix sums, the step's own reward included) and ``"timestep"`` = ``0..L-1``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_defog.data.trajectory_buffer import relabel_return_to_go
        >>> traj = TensorDict({("next", "reward"): torch.tensor([[1.], [2.], [3.]]),
        ...                    # the exploration target
        ...                    "return_to_go": torch.full((3, 1), 7200.0)}, [3])
        >>> relabel_return_to_go(traj)["return_to_go"].squeeze(-1).tolist()
        [6.0, 5.0, 3.0]
    """
    check_flat_data(traj, "trajectory")
    n = traj.shape[0]
    base = traj.exclude("return_to_go", "timestep")
    index = TrajectoryIndex.from_starts(torch.zeros(n, dtype=torch.bool))  # one trajectory
    return add_trajectory_keys(base, traj_key=None, index=index)


def _split(data: TensorDictBase, index: TrajectoryIndex) -> List[TensorDictBase]:
    return [data[int(s): int(s) + int(n)] for s, n in zip(index.starts.tolist(), index.lengths.tolist())]


def top_trajectories(data: TensorDictBase, n: int) -> List[TensorDictBase]:
    """The ``n`` trajectories of a flat dataset with the highest returns, in increasing order of
    return (ODT's seeding of its online buffer: the worst seeds are evicted first)."""
    index = TrajectoryIndex.from_data(data)
    reward = data.get(("next", "reward")).reshape(-1).double()
    csum = torch.cat([reward.new_zeros(1), reward.cumsum(0)])
    returns = csum[index.starts + index.lengths] - csum[index.starts]
    order = torch.argsort(returns, stable=True)[-int(n):]
    trajs = _split(data, index)
    return [trajs[i] for i in order.tolist()]


class TrajectoryReplayBuffer:
    """A FIFO of whole trajectories that samples frame-dropped ``[B, K]`` windows (ODT's replay).

    Args:
        capacity (int): trajectories kept (ODT: 1000); the oldest leave first.

    Keyword Args:
        context_len, batch_size: window length ``K`` and windows per batch.
        drop_rate, update_interval, length_weighted, seed, device: see
            :class:`~torchrl_defog.data.FrameDropSampler` (``drop_rate`` 0: no train-time dropping,
            the ODT baseline). Trajectories are drawn in proportion to their length, as ODT does.

        transform (callable, optional): a replay-buffer transform run on every sample (as
            TorchRL buffers' ``transform=``; e.g. a ``RenameTransform`` to the ``*_cat`` names).
        true_observation_key (NestedKey, optional): where a collector batch carries the true
            frames (e.g. copied before ``FrameDropTransform`` with
            ``RenameTransform(create_copy=True)``); they are stored as ``"observation"``.
        reward_scale_tolerance (float, optional): how far, as a factor, the reward scale of
            the trajectories of a later ``extend`` may be from the recorded one before they are
            refused. The scale is the mean absolute reward per step, all steps of one ``extend``
            together (short trajectories included); the recorded one, :attr:`reward_scale`, is
            that of the first trajectories given (the data the buffer is seeded with). Defaults
            to 10: ``RewardScaling(0.1)`` or stronger is refused (TorchRL's DT pipeline uses
            0.001; 0.05 is 20x). Returns of another level pass (a policy that falls early earns
            a smaller return over fewer steps, not a smaller reward per step), and so do
            per-step levels within the factor: on the package's generated MuJoCo datasets the
            per-trajectory mean ``|reward|`` spans 8.9x on Hopper (random to expert) but 19.6x
            on Walker2d, and a HalfCheetah standing still earns about 0, so a policy far below
            the seeded data can be refused too: pass a larger factor, or ``None`` (no check),
            then. A batch whose rewards are all 0 is not judged.

    ``extend(trajectories)`` takes a list of whole trajectories, or a TensorDict as a collector
    gives it (``[B, T]`` or flat ``[N]``, TorchRL's ``ReplayBufferTrainer`` hands either), split
    into trajectories at ``("collector", "traj_ids")`` changes (else at done flags; a piece the
    batch cuts enters as truncated). It relabels each one's return-to-go from its rewards
    (hindsight), gives it a fresh ``"episode"`` id, evicts the oldest beyond ``capacity`` and asks
    the sampler for a new drop mask over the new contents. The buffer stores true frames by
    design (the robot's own log: only the link drops frames): a batch whose ``frame_dropped``
    says it holds dropped frames, with no ``true_observation_key`` entry, is refused. It also
    refuses, in one line, trajectories whose reward scale differs from the first ones' (an env
    with ``RewardScaling`` beside raw offline data): the scale is recorded with the contents.
    ``sample()`` is the TorchRL buffer's. ``state_dict()`` holds the contents as tensors (plain
    data, for ``weights_only`` checkpoints); the sampler's own state is
    ``buffer.sampler.state_dict()`` (the trainer saves it as ``_sampler``).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_defog.data.trajectory_buffer import TrajectoryReplayBuffer
        >>> def traj(length, r):
        ...     return TensorDict({"observation": torch.randn(length, 4),
        ...                        "action": torch.zeros(length, 2),
        ...                        ("next", "reward"): torch.full((length, 1), r)}, [length])
        >>> rb = TrajectoryReplayBuffer(2, context_len=5, batch_size=3, drop_rate=0.5, seed=0)
        >>> rb.extend([traj(10, 1.0), traj(8, 2.0), traj(12, 3.0)])  # the first one is evicted
        1
        >>> rb.num_trajectories, len(rb), rb.sample().shape
        (2, 20, torch.Size([3, 5]))
        >>> rb.trajectory(0)["return_to_go"][0].item()  # hindsight: 8 steps of reward 2
        16.0
    """

    def __init__(
        self,
        capacity: int,
        *,
        context_len: int,
        batch_size: int,
        drop_rate=0.0,
        update_interval: Optional[int] = 100,
        length_weighted: bool = True,
        seed: Optional[int] = None,
        device=None,
        transform=None,
        true_observation_key=None,
        reward_scale_tolerance: Optional[float] = 10.0,
    ):
        if isinstance(capacity, bool) or int(capacity) < 1:
            raise ValueError(f"capacity (trajectories) must be >= 1, got {capacity!r}")
        self.capacity = int(capacity)
        self.batch_size = int(batch_size)
        self.device = device
        self.sampler = FrameDropSampler(
            context_len, drop_rate=drop_rate, update_interval=update_interval,
            length_weighted=length_weighted, seed=seed, device=device,
        )
        self._trajs: List[TensorDictBase] = []
        self._next_id = 0
        self._rb: Optional[TensorDictReplayBuffer] = None
        self._template: Optional[TensorDictBase] = None
        self.transform = transform
        self.true_observation_key = true_observation_key
        if reward_scale_tolerance is not None and not float(reward_scale_tolerance) > 1.0:
            raise ValueError(f"reward_scale_tolerance must be a factor > 1 or None, got {reward_scale_tolerance!r}")
        self.reward_scale_tolerance = None if reward_scale_tolerance is None else float(reward_scale_tolerance)
        #: mean absolute step reward of the first trajectories (the data the buffer was seeded with)
        self.reward_scale: Optional[float] = None

    # -- contents ---------------------------------------------------------------------------
    @property
    def _sampler(self) -> FrameDropSampler:  # what OfflineTrainer.state_dict saves
        return self.sampler

    @property
    def num_trajectories(self) -> int:
        return len(self._trajs)

    def __len__(self) -> int:
        return sum(int(t.shape[0]) for t in self._trajs)

    def trajectory(self, i: int) -> TensorDictBase:
        """The ``i``-th stored trajectory (0: the oldest)."""
        return self._trajs[i]

    def returns(self) -> torch.Tensor:
        """float64 ``[T]``: the return of every stored trajectory, oldest first."""
        return torch.tensor([float(t.get(("next", "reward")).double().sum()) for t in self._trajs], dtype=torch.float64)

    def _normalise(self, traj: TensorDictBase) -> TensorDictBase:
        n = check_flat_data(traj, "trajectory")
        if traj.get(("next", "reward"), None) is None:
            raise KeyError("a trajectory needs its true rewards ('next', 'reward') to relabel its return-to-go")
        traj = relabel_return_to_go(traj.exclude("episode"))
        flags = {}
        for key in (("next", "done"), ("next", "terminated"), ("next", "truncated")):
            v = traj.get(key, None)
            flags[key] = torch.zeros(n, 1, dtype=torch.bool) if v is None else v.reshape(n, 1).bool()
        if traj.get(("next", "done"), None) is None:  # the last step ends the trajectory
            flags[("next", "done")][-1] = True
        out = TensorDict({}, [n])
        for key in BUFFER_KEYS:
            if key == "episode":
                value = torch.full((n,), self._next_id, dtype=torch.int64)
            elif key in flags:
                value = flags[key]
            else:
                value = traj.get(key, None)
                if value is None:
                    raise KeyError(f"a trajectory lacks {key!r} (keys: {sorted(map(str, traj.keys(True, True)))})")
            if self._template is not None:
                ref = self._template.get(key)
                if value.shape[1:] != ref.shape[1:]:
                    raise ValueError(
                        f"trajectory entry {key!r} has per-step shape {tuple(value.shape[1:])}, the buffer "
                        f"holds {tuple(ref.shape[1:])}"
                    )
                value = value.to(ref.dtype)
            out.set(key, value.cpu())
        self._next_id += 1
        if self._template is None:
            self._template = out[:1].clone()
        return out

    def extend(self, trajectories) -> int:
        """Append whole trajectories (hindsight-relabelled); returns how many old ones left.
        ``trajectories``: a sequence of trajectories, or one TensorDict as a collector gives it."""
        if isinstance(trajectories, TensorDictBase):
            trajectories = self._from_batch(trajectories)
        self._check_reward_scale(trajectories)
        new = [self._normalise(t) for t in trajectories]
        if not new:
            return 0
        self._trajs.extend(new)
        evicted = max(len(self._trajs) - self.capacity, 0)
        if evicted:
            self._trajs = self._trajs[evicted:]
        self._rebuild()
        self.sampler.request_redraw()  # one mask over the new contents
        return evicted

    def _from_batch(self, batch: TensorDictBase) -> List[TensorDictBase]:
        """A collector's batch (``[B, T]`` or ``[N]``) as whole trajectories of true frames."""
        if batch.ndim == 2:  # [B, T]: each row on its own, padded steps (collector mask) left out
            mask = batch.get(("collector", "mask"), None)
            rows = [batch[i] if mask is None else batch[i][mask[i]] for i in range(batch.shape[0])]
            return [t for row in rows for t in self._from_batch(row)]
        if batch.ndim != 1:
            raise ValueError(f"a collector batch must be [B, T] or [N], got batch size {tuple(batch.shape)}")
        if batch.numel() == 0:
            return []
        dropped = batch.get("frame_dropped", None)
        if self.true_observation_key is not None:
            true = batch.get(self.true_observation_key, None)
            if true is None:
                raise KeyError(f"TrajectoryReplayBuffer: the batch has no {self.true_observation_key!r} "
                               f"(true_observation_key; keys: {sorted(map(str, batch.keys(True, True)))})")
            batch = batch.clone(False)
            batch.set("observation", true)
        elif dropped is not None and bool(dropped.any()):
            raise ValueError(
                "TrajectoryReplayBuffer stores true frames, and this batch holds dropped (held) ones "
                f"({int(dropped.sum())} of {dropped.numel()} steps have frame_dropped): copy the true frame before "
                "FrameDropTransform (RenameTransform(['observation'], ['true_observation'], create_copy=True)) and "
                "pass true_observation_key='true_observation'"
            )
        n = batch.shape[0]
        ids = batch.get(("collector", "traj_ids"), None)
        if ids is not None:
            ids = ids.reshape(n)
            cut = torch.ones(n, dtype=torch.bool)
            cut[1:] = ids[1:] != ids[:-1]
        else:
            done = batch.get(("next", "done"), torch.zeros(n, 1, dtype=torch.bool)).reshape(n).bool()
            cut = torch.ones(n, dtype=torch.bool)
            cut[1:] = done[:-1]
        starts = cut.nonzero().flatten().tolist() + [n]
        out = []
        for a, b in zip(starts[:-1], starts[1:]):
            traj = batch[a:b].clone()
            done = traj.get(("next", "done"), None)
            if done is not None and not bool(done[-1]):  # cut by the batch: it ends truncated
                truncated = traj.get(("next", "truncated"), torch.zeros_like(done)).clone()
                truncated[-1] = True
                traj.set(("next", "truncated"), truncated)
                done = done.clone()
                done[-1] = True
                traj.set(("next", "done"), done)
            out.append(traj)
        return out

    def _check_reward_scale(self, trajectories) -> None:
        """Record the first trajectories' reward scale; refuse later ones more than the tolerance
        factor away from it (see ``reward_scale_tolerance``)."""
        rewards = [t.get(("next", "reward"), None) for t in trajectories]
        rewards = [r.reshape(-1).double() for r in rewards if r is not None and r.numel()]
        if not rewards:
            return
        steps = torch.cat(rewards)
        scale = float(steps.abs().mean())
        if self.reward_scale is None:
            if scale > 0:  # rewards all 0 say nothing of a scale: the next trajectories set it
                self.reward_scale = scale
            return
        ref, tol = self.reward_scale, self.reward_scale_tolerance
        if tol is None or scale == 0 or ref / tol <= scale <= ref * tol:
            return
        raise ValueError(
            f"TrajectoryReplayBuffer: these trajectories' rewards are on another scale (mean |reward| {scale:.4g} "
            f"per step over {steps.numel()} steps, {scale / ref:.3g}x the {ref:.4g} recorded from the data the buffer "
            f"was seeded with; reward_scale_tolerance={tol:g}): an env transform such as RewardScaling scales them; "
            "store the env's raw rewards (or pass reward_scale_tolerance=None for data of a much lower level)"
        )

    def _rebuild(self) -> None:
        data = torch.cat(self._trajs, 0)
        storage = FrameDropStorage(data, device="cpu" if self.device is None else self.device)
        self.sampler.extend(None)  # trajectory boundaries recomputed at the next sample
        self._rb = TensorDictReplayBuffer(
            storage=storage, sampler=self.sampler, writer=ImmutableDatasetWriter(), batch_size=self.batch_size,
            transform=self.transform,
        )
        self.sampler.prepare(storage)

    def sample(self, batch_size: Optional[int] = None) -> TensorDictBase:
        """``[batch_size, K]`` windows (default: the buffer's ``batch_size``)."""
        if self._rb is None:
            raise RuntimeError("the trajectory buffer is empty: extend() it first")
        if batch_size is not None and int(batch_size) != self.batch_size:
            raise ValueError(f"TrajectoryReplayBuffer samples batches of {self.batch_size} windows (its batch_size), "
                             f"got batch_size={batch_size}: build it with batch_size={batch_size}")
        return self._rb.sample()

    # -- state ------------------------------------------------------------------------------
    def state_dict(self) -> dict:
        if not self._trajs:
            return {"data": None, "lengths": [], "next_id": self._next_id, "reward_scale": self.reward_scale}
        data = torch.cat(self._trajs, 0)
        return {
            "data": data.to_dict(),
            "lengths": [int(t.shape[0]) for t in self._trajs],
            "next_id": self._next_id,
            "reward_scale": self.reward_scale,
        }

    def load_state_dict(self, state: dict) -> None:
        self._next_id = int(state["next_id"])
        self.reward_scale = state.get("reward_scale")  # None in checkpoints written before it was kept
        if state["data"] is None:
            self._trajs, self._rb = [], None
            return
        lengths = [int(n) for n in state["lengths"]]
        data = TensorDict.from_dict(state["data"], batch_size=[sum(lengths)])
        self._trajs, start = [], 0
        for n in lengths:
            self._trajs.append(data[start: start + n])
            start += n
        self._template = self._trajs[0][:1].clone()
        self._rebuild()
