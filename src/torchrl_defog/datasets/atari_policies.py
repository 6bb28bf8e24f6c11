"""Scripted Atari behaviour policies that read the emulator RAM (no pixel learning).

Each policy is ``policy(ale) -> action index`` over the game's minimal action set (the ALE v5
default), stateful across the steps of one episode (call :meth:`reset` at episode start).

- Breakout: the paddle tracks the ball. RAM 72 is the paddle x, 99 / 101 the ball x / y (y is 0
  while no ball is in play, then the policy presses FIRE). The paddle's centre (x + 5) aims at
  where the falling ball will cross the paddle's height.
- Qbert / Seaquest: a one-step lookahead over the emulator (``cloneState`` / ``restoreState``):
  every action is tried for a few frames followed by repeating it, and the one with the best
  (reward - life-loss penalty) is taken; ties break at random. No RAM semantics are needed, and
  it is far better than random.
"""
from __future__ import annotations

import numpy as np

__all__ = ["BreakoutTracker", "LookaheadPolicy", "make_behaviour_policy"]


class BreakoutTracker:
    """Paddle-tracks-the-ball controller for ``ALE/Breakout-v5`` (actions NOOP, FIRE, RIGHT, LEFT).

    While the ball falls it aims at the x where the ball will reach the paddle (straight-line
    extrapolation from its last displacement, reflected off the side walls), else one step ahead.
    """

    NOOP, FIRE, RIGHT, LEFT = 0, 1, 2, 3
    PADDLE_Y = 177  # ball y (RAM 101) where the paddle hits it
    WALLS = (55, 195)  # ball x range used for the reflections

    def __init__(self, offset: int = 5, dead_band: int = 2):
        self.offset, self.dead_band = int(offset), int(dead_band)
        self.reset()

    def reset(self) -> None:
        self._prev = None

    def _landing_x(self, x: float, y: int, vx: int, vy: int) -> float:
        if vy <= 0 or y >= self.PADDLE_Y:
            return x + vx
        lo, hi = self.WALLS
        w = hi - lo
        u = (x + vx * (self.PADDLE_Y - y) / vy - lo) % (2 * w)
        return lo + (u if u <= w else 2 * w - u)

    def __call__(self, ale) -> int:
        ram = ale.getRAM()
        paddle, ball_x, ball_y = int(ram[72]), int(ram[99]), int(ram[101])
        vx, vy = (0, 0) if self._prev is None else (ball_x - self._prev[0], ball_y - self._prev[1])
        self._prev = (ball_x, ball_y)
        if ball_y == 0:
            return self.FIRE
        target = self._landing_x(ball_x, ball_y, vx, vy)
        centre = paddle + self.offset
        if target > centre + self.dead_band:
            return self.RIGHT
        if target < centre - self.dead_band:
            return self.LEFT
        return self.NOOP


class LookaheadPolicy:
    """Greedy lookahead on the emulator: try each action for ``depth`` steps, keep the best.

    Args:
        n_actions: size of the minimal action set.
        depth: steps simulated per candidate action (the action is repeated).
        life_penalty: subtracted from the simulated reward when a life is lost.
        rng: tie-breaking generator.
    """

    def __init__(self, n_actions: int, depth: int = 6, life_penalty: float = 1000.0, rng=None):
        self.n_actions, self.depth, self.life_penalty = int(n_actions), int(depth), float(life_penalty)
        self.rng = rng if rng is not None else np.random.default_rng(0)

    def reset(self) -> None:
        pass

    def __call__(self, ale) -> int:
        actions = ale.getMinimalActionSet()
        state = ale.cloneState()
        lives = ale.lives()
        scores = np.empty(len(actions))
        for i, a in enumerate(actions):
            total = 0.0
            for _ in range(self.depth):
                for _ in range(4):  # frameskip 4, as the env
                    total += ale.act(a)
                if ale.game_over() or ale.lives() < lives:
                    total -= self.life_penalty
                    break
            scores[i] = total
            ale.restoreState(state)
        best = np.flatnonzero(scores == scores.max())
        return int(self.rng.choice(best))


def make_behaviour_policy(game: str, n_actions: int, rng=None):
    """The scripted controller of ``game`` (``breakout``, ``qbert``, ``seaquest``)."""
    if game == "breakout":
        return BreakoutTracker()
    if game == "qbert":
        return LookaheadPolicy(n_actions, depth=8, rng=rng)
    if game == "seaquest":
        return LookaheadPolicy(n_actions, depth=4, rng=rng)
    raise ValueError(f"no behaviour policy for game {game!r}; expected breakout, qbert or seaquest")
