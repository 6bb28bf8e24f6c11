"""Atari (ALE) through TorchRL with DQN-style preprocessing in torch ops.

The pipeline (:func:`make_atari_env`):

``GymWrapper(SyncVectorEnv(ALE/<Game>-v5, grayscale, frameskip 4))`` ->
:class:`AtariPreprocess` (210x160 grayscale -> 84x84 ``uint8`` by area averaging with
:func:`torch.nn.functional.interpolate`) -> TorchRL ``CatFrames(4, dim=-3)`` (the last 4 frames,
``[*batch, 4, 84, 84]``, the first frame repeated at reset).

Rewards are the raw game scores (no clipping). gymnasium's ``AtariPreprocessing`` needs OpenCV
and TorchRL's ``Resize`` torchvision; neither is needed here. The dataset side
(:mod:`torchrl_defog.datasets.atari`) applies the same :func:`preprocess_frame` to the frames it
records and stacks them the same way at load time, so a dataset observation and an env
observation of the same state are equal bytes.
"""
from __future__ import annotations

from typing import Optional, Sequence

import torch
from torch.nn import functional as F
from torchrl.data import Bounded
from torchrl.envs import CatFrames, Compose, Transform, TransformedEnv
from torchrl.envs.transforms.transforms import _apply_to_composite

from .registry import ATARI_ENVS as ATARI_GAMES

__all__ = [
    "ATARI_GAMES",
    "AtariPreprocess",
    "atari_game",
    "is_atari",
    "make_ale_env",
    "make_atari_env",
    "preprocess_frame",
    "FRAME_SIZE",
    "FRAME_STACK",
]

FRAME_SIZE = 84
FRAME_STACK = 4


def is_atari(env: str) -> bool:
    """Whether ``env`` names an Atari game known here (short name or gymnasium id)."""
    try:
        atari_game(env)
    except ValueError:
        return False
    return True


def atari_game(env: str):
    """Look a game up by short name (``"breakout"``) or gymnasium id (``"ALE/Breakout-v5"``)."""
    key = str(env).lower()
    if key in ATARI_GAMES:
        return ATARI_GAMES[key]
    for g in ATARI_GAMES.values():
        if g.env_id.lower() == key:
            return g
    raise ValueError(f"unknown Atari game {env!r}; expected one of {sorted(ATARI_GAMES)}")


def preprocess_frame(frame: torch.Tensor, size: int = FRAME_SIZE) -> torch.Tensor:
    """``[*batch, H, W]`` grayscale ``uint8`` -> ``[*batch, size, size]`` ``uint8`` (area resize).

    Examples:
        >>> import torch
        >>> preprocess_frame(torch.full((210, 160), 7, dtype=torch.uint8)).unique().tolist()
        [7]
    """
    frame = torch.as_tensor(frame)
    if frame.ndim < 2:
        raise ValueError(f"frame must be [*batch, H, W], got shape {tuple(frame.shape)}")
    lead = frame.shape[:-2]
    x = frame.reshape(-1, 1, *frame.shape[-2:]).float()
    x = F.interpolate(x, size=(size, size), mode="area")
    return x.round_().clamp_(0, 255).to(torch.uint8).reshape(*lead, size, size)


class AtariPreprocess(Transform):
    """Resizes ALE grayscale frames ``[*batch, 210, 160]`` to ``[*batch, 1, size, size]`` ``uint8``.

    The channel dim is where ``CatFrames(dim=-3)`` stacks frames.

    Args:
        in_keys (sequence of NestedKey): frame entries. Defaults to ``["observation"]``.
        size (int): output side. Defaults to 84.

    Examples:
        >>> from torchrl_defog.envs.atari import AtariPreprocess, make_ale_env
        >>> from torchrl.envs import TransformedEnv
        >>> env = TransformedEnv(make_ale_env("breakout", [0]), AtariPreprocess())
        >>> env.reset()["observation"].shape
        torch.Size([1, 1, 84, 84])
        >>> env.close()
    """

    def __init__(self, in_keys: Optional[Sequence] = None, size: int = FRAME_SIZE):
        in_keys = list(in_keys or ["observation"])
        super().__init__(in_keys=in_keys, out_keys=list(in_keys))
        self.size = int(size)

    def _apply_transform(self, obs: torch.Tensor) -> torch.Tensor:
        return preprocess_frame(obs, self.size).unsqueeze(-3)

    def _reset(self, tensordict, tensordict_reset):
        return self._call(tensordict_reset)

    @_apply_to_composite
    def transform_observation_spec(self, spec):
        return Bounded(
            0, 255, shape=(*spec.shape[:-2], 1, self.size, self.size), dtype=torch.uint8,
            device=spec.device,
        )


def _ale_kwargs(repeat_action_probability: float) -> dict:
    return dict(obs_type="grayscale", frameskip=4, repeat_action_probability=repeat_action_probability)


def make_ale_env(
    game: str,
    env_seeds: Sequence[int],
    *,
    repeat_action_probability: float = 0.25,
):
    """``len(env_seeds)`` raw ALE envs (grayscale, frameskip 4, sticky actions) as one TorchRL env.

    Each sub-env is seeded once with its own seed (partial resets continue its own RNG), and
    gymnasium's autoreset is disabled so TorchRL handles partial resets, as in
    :func:`~torchrl_defog.eval.sweep.make_eval_env`. Actions are one-hot (TorchRL's default).
    """
    import ale_py
    import gymnasium as gym
    from torchrl.envs.libs.gym import GymWrapper

    gym.register_envs(ale_py)
    env_id = atari_game(game).env_id
    kw = _ale_kwargs(repeat_action_probability)
    vec = gym.vector.SyncVectorEnv(
        [lambda: gym.make(env_id, **kw) for _ in range(len(env_seeds))],
        autoreset_mode=gym.vector.AutoresetMode.DISABLED,
    )
    vec.reset(seed=[int(s) for s in env_seeds])
    return GymWrapper(vec)


def make_atari_env(
    game: str,
    env_seeds: Sequence[int] = (0,),
    *,
    repeat_action_probability: float = 0.25,
    frame_stack: int = FRAME_STACK,
    size: int = FRAME_SIZE,
) -> TransformedEnv:
    """The preprocessed Atari env: ``"observation"`` is ``uint8 [N, frame_stack, size, size]``.

    Use it as the ``env_factory`` of :func:`~torchrl_defog.eval.evaluate_drop_rates` (the sweep
    adds step counting, the return-to-go target and frame dropping on top).

    Examples:
        >>> from torchrl_defog.envs.atari import make_atari_env
        >>> env = make_atari_env("breakout", [0, 1])
        >>> td = env.rollout(3, break_when_any_done=False)
        >>> td["observation"].shape, td["observation"].dtype
        (torch.Size([2, 3, 4, 84, 84]), torch.uint8)
        >>> env.close()
    """
    base = make_ale_env(game, env_seeds, repeat_action_probability=repeat_action_probability)
    return TransformedEnv(
        base,
        Compose(
            AtariPreprocess(size=size),
            CatFrames(N=int(frame_stack), dim=-3, in_keys=["observation"], padding="same"),
        ),
    )
