"""FrameDelayTransform: frames that arrive late (or never), as a TorchRL env transform."""
from __future__ import annotations

from typing import Optional, Sequence

import torch
from tensordict import NestedKey, TensorDictBase, unravel_key
from torchrl.data import Categorical, Composite, Unbounded
from torchrl.envs import Transform

from ._frame_drop_placement import check_placement, register_placement_role

__all__ = ["FrameDelayTransform"]

_NEVER = torch.iinfo(torch.int64).max // 4


class FrameDelayTransform(Transform):
    """Delivers each frame ``d`` steps late, ``d`` drawn per frame; the agent holds the newest
    frame that has arrived.

    Frame ``j`` (the entries of ``in_keys`` after step ``j``) gets a delay ``d_j`` and arrives at
    step ``j + d_j``; a frame may also be lost (``drop_rate``). At step ``t`` the entries of
    ``in_keys`` are those of the newest frame arrived by ``t``, ``j* = max{j <= t: j + d_j <= t}``,
    and ``drop_span_key`` is its age ``t - j*``: drops and delays share one span, so a frame
    delivered ``a`` steps late is, to DeFog, a span of ``a`` (the same arithmetic as
    :func:`~torchrl_defog.deploy.arrival_spans` at train time and
    :class:`~torchrl_defog.deploy.DeFogController` ``act(obs, reward, age=a)`` at deploy time).
    The reset frame arrives at once. With ``"return_to_go"`` (after a ``TargetReturn(...,
    mode="reduce")``) in ``in_keys`` the return-to-go is the one of frame ``j*``; the true value
    is restored before the inner step (the ``TargetReturn`` trap) and rewards stay true.

    The delay history (``max_delay + 1`` frames) is kept in the transform, not in the
    tensordict: use it on one env or outside a batched env (``TransformedEnv(SerialEnv(...),
    t)``), and step from the env's own outputs.

    Place it as :class:`~torchrl_defog.envs.FrameDropTransform` (right after ``TargetReturn`` in a
    TorchRL Decision Transformer pipeline, before ``UnsqueezeTransform`` / ``CatFrames``): after a
    transform that derives new entries from its ``in_keys`` it raises a
    :class:`~torchrl_defog.envs.frame_drop.FrameDropPlacementError` (a ``ValueError``), when
    attached or at the first reset.

    Args:
        max_delay (int): largest delay; delays are uniform on ``0..max_delay`` unless
            ``delay_probs`` is given.

    Keyword Args:
        in_keys (sequence of NestedKey): entries delivered late. Defaults to ``("observation",)``.
        delay_probs (sequence of float, optional): probability of each delay ``0..max_delay``.
        drop_rate (float): probability that a frame never arrives. Defaults to 0.
        delays (sequence of int, optional): the delay of frame ``t`` of every episode (a
            recorded trace, or a test); draws are then not used. Frames past its end are on time.
        drop_span_key, dropped_key: output keys (span, and ``span > 0``).
        seed (int): seed of the delay / drop draws (a ``torch.Generator`` of its own; neither
            ``torch.manual_seed`` nor ``env.set_seed`` reaches it). Defaults to 0.

    Examples:
        >>> import torch
        >>> from torchrl.envs import GymEnv, TransformedEnv
        >>> from torchrl_defog.envs import FrameDelayTransform
        >>> delay = FrameDelayTransform(3, delays=[0, 2, 0, 0, 3, 2, 0, 0])
        >>> env = TransformedEnv(GymEnv("Pendulum-v1"), delay)
        >>> td = env.rollout(7)
        >>> # frame 1 arrives at 3; frames 4, 5 at 7
        >>> td["next", "drop_span"].squeeze(-1).tolist()
        [1, 0, 0, 1, 2, 0, 0]
    """

    def __init__(self, max_delay: int, *, in_keys: Sequence[NestedKey] = ("observation",),
                 delay_probs: Optional[Sequence[float]] = None, drop_rate: float = 0.0,
                 delays: Optional[Sequence[int]] = None, drop_span_key: NestedKey = "drop_span",
                 dropped_key: NestedKey = "frame_dropped", seed: int = 0):
        if isinstance(max_delay, bool) or int(max_delay) != max_delay or max_delay < 0:
            raise ValueError(f"max_delay must be an integer >= 0, got {max_delay!r}.")
        if isinstance(in_keys, (str, tuple)):
            in_keys = [in_keys]
        in_keys = [unravel_key(k) for k in in_keys]
        super().__init__(in_keys=in_keys, out_keys=in_keys)
        self.max_delay = int(max_delay)
        if delay_probs is None:
            delay_probs = [1.0] * (self.max_delay + 1)
        probs = torch.as_tensor(delay_probs, dtype=torch.float64)
        if probs.shape != (self.max_delay + 1,) or bool((probs < 0).any()) or not float(probs.sum()) > 0:
            raise ValueError(f"delay_probs must be {self.max_delay + 1} non-negative numbers (delays "
                             f"0..{self.max_delay}) with a positive sum, got {list(delay_probs)}.")
        self.delay_probs = probs / probs.sum()
        if not 0.0 <= float(drop_rate) <= 1.0:
            raise ValueError(f"drop_rate must be in [0, 1], got {drop_rate}.")
        self.drop_rate = float(drop_rate)
        if delays is not None:
            delays = torch.as_tensor(delays, dtype=torch.long)
            if delays.ndim != 1 or bool((delays < 0).any()) or bool((delays > self.max_delay).any()):
                raise ValueError(f"delays must be a 1-D sequence of ints in 0..{self.max_delay}, got {delays.tolist()}.")
        self.delays = delays
        self.drop_span_key, self.dropped_key = unravel_key(drop_span_key), unravel_key(dropped_key)
        self.generator = torch.Generator().manual_seed(int(seed))
        self._hist = None

    # -- placement ----------------------------------------------------------------------------
    def set_container(self, container) -> None:
        super().set_container(container)
        # refuse a place after a transform deriving new entries from the delayed ones (they would
        # be built from on-time frames); checked again at the first reset after a chain change
        self.__dict__["_placement_ok"] = False
        self.__dict__["_placement_ok"] = check_placement(self)

    def empty_cache(self) -> None:
        self.__dict__["_placement_ok"] = False
        super().empty_cache()

    # -- specs --------------------------------------------------------------------------------
    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        scalar = (*observation_spec.shape, 1)
        for key in self.in_keys:
            if key not in observation_spec.keys(True, True):
                raise KeyError(f"FrameDelayTransform: in_key {key!r} is not in the observation spec "
                               f"({list(observation_spec.keys(True, True))}).")
        observation_spec[self.drop_span_key] = Unbounded(shape=scalar, dtype=torch.int64, device=observation_spec.device)
        observation_spec[self.dropped_key] = Categorical(2, shape=scalar, dtype=torch.bool, device=observation_spec.device)
        return observation_spec

    # -- state ----------------------------------------------------------------------------------
    def _draw(self, t: torch.Tensor) -> torch.Tensor:
        n = t.numel()
        if self.delays is not None:
            seq = self.delays
            d = torch.where(t < seq.numel(), seq[t.clamp(max=max(seq.numel() - 1, 0))], torch.zeros_like(t))
        else:
            d = torch.multinomial(self.delay_probs, n, replacement=True, generator=self.generator)
        if self.drop_rate > 0:
            lost = torch.rand(n, generator=self.generator) < self.drop_rate
            d = torch.where(lost, torch.full_like(d, _NEVER), d)
        return d

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        if not self.__dict__.get("_placement_ok"):
            self.__dict__["_placement_ok"] = check_placement(self)
        shape = tensordict_reset.batch_size
        n = shape.numel()
        H = self.max_delay + 1
        reset = None if tensordict is None else tensordict.get("_reset", None)
        reset = torch.ones(n, dtype=torch.bool) if reset is None or self._hist is None else reset.reshape(n).cpu()
        fresh = {k: tensordict_reset.get(k).reshape(n, *tensordict_reset.get(k).shape[len(shape):]) for k in self.in_keys}
        if self._hist is None or next(iter(self._hist.values())).shape[0] != n:
            self._hist = {k: v.unsqueeze(1).repeat(1, H, *([1] * (v.ndim - 1))) for k, v in fresh.items()}
            self._held = {k: v.clone() for k, v in fresh.items()}
            self._arrive = torch.full((n, H), _NEVER, dtype=torch.long)
            self._t = torch.zeros(n, dtype=torch.long)
            self._held_j = torch.zeros(n, dtype=torch.long)
            self._span = torch.zeros(n, dtype=torch.long)
        r = reset.to(self._t.device)
        for k, v in fresh.items():
            rv = r.view(n, *([1] * (v.ndim - 1)))
            self._hist[k] = torch.where(rv.unsqueeze(1), v.unsqueeze(1).expand_as(self._hist[k]), self._hist[k])
            self._held[k] = torch.where(rv, v, self._held[k])
            tensordict_reset.set(k, self._held[k].reshape(*shape, *v.shape[1:]))
        self._arrive = torch.where(r.unsqueeze(1), torch.full_like(self._arrive, _NEVER), self._arrive)
        self._arrive[:, 0] = torch.where(r, torch.zeros_like(self._t), self._arrive[:, 0])
        self._t = torch.where(r, torch.zeros_like(self._t), self._t)
        self._held_j = torch.where(r, torch.zeros_like(self._t), self._held_j)
        self._span = torch.where(r, torch.zeros_like(self._span), self._span)
        self._write(tensordict_reset, shape)
        return tensordict_reset

    def _write(self, td: TensorDictBase, shape) -> None:
        span = self._span.reshape(*shape, 1).to(td.device) if td.device is not None else self._span.reshape(*shape, 1)
        td.set(self.drop_span_key, span)
        td.set(self.dropped_key, span > 0)

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        # the env below computes the next return-to-go from the true one, not the delayed one
        if self._hist is not None:
            shape = tensordict.batch_size
            for k in self.in_keys:
                if k in tensordict.keys(True, True):
                    v = self._hist[k][:, 0]
                    tensordict.set(k, v.reshape(*shape, *v.shape[1:]).to(tensordict.get(k).device))
        return tensordict

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        if self._hist is None:
            raise RuntimeError("FrameDelayTransform: step before reset.")
        shape = next_tensordict.batch_size
        n = shape.numel()
        H = self.max_delay + 1
        self._t = self._t + 1
        t = self._t
        self._arrive = torch.cat(((t + self._draw(t)).unsqueeze(1), self._arrive[:, :-1]), dim=1)
        ages = torch.arange(H).unsqueeze(0)                                 # [1, H]
        arrived = (self._arrive <= t.unsqueeze(1)) & (ages <= t.unsqueeze(1))  # frame t - a has arrived
        newest_age = torch.where(arrived, ages, torch.full_like(ages, H)).min(1).values  # H: none
        newer = (newest_age < H) & (t - newest_age > self._held_j)
        self._held_j = torch.where(newer, t - newest_age, self._held_j)
        rows = torch.arange(n)
        for k in self.in_keys:
            v = next_tensordict.get(k)
            v = v.reshape(n, *v.shape[len(shape):])
            self._hist[k] = torch.cat((v.unsqueeze(1), self._hist[k][:, :-1]), dim=1)
            pick = self._hist[k][rows, newest_age.clamp(max=H - 1)]
            self._held[k] = torch.where(newer.view(n, *([1] * (v.ndim - 1))), pick, self._held[k])
            next_tensordict.set(k, self._held[k].reshape(*shape, *v.shape[1:]).clone())
        self._span = t - self._held_j
        self._write(next_tensordict, shape)
        return next_tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        raise NotImplementedError("FrameDelayTransform is an env transform; for offline data use "
                                  "FrameDropSampler(max_delay=...) / torchrl_defog.deploy.arrival_spans.")


register_placement_role(
    FrameDelayTransform, "drop_process",
    describe=lambda t: f"FrameDelayTransform(max_delay={t.max_delay}, drop_rate={t.drop_rate:g}, in_keys={list(t.in_keys)})",
)
