"""A lossy, late UDP link on localhost: packets, loss / delay injectors, a delayed sender.

Packets (little-endian): ``magic "DF" | kind u8 | episode u32 | seq u32 | t_send f64`` then a
payload: an observation packet carries the true cumulative reward before its step (f64) and
the observation (f32 each); an action packet the action (f32 each), ``seq`` being the control
step it is for; hello / ack / error packets carry UTF-8 JSON; bye (the robot leaves) and end (its episode ended)
are empty. Control packets (hello, end, bye) and actions do not go through the injector. ``t_send`` is the nominal
time of the frame on ``time.monotonic()`` (one clock for both processes on one host).

Injectors decide, per observation packet, its extra delay in seconds or ``None`` (lost). The
first frame of an episode (``seq == 0``) is never lost nor delayed (the reset frame, as in the
paper). Torch-free; ``numpy`` only.
"""
from __future__ import annotations

import heapq
import json
import math
import socket
import struct
import time
from pathlib import Path
from typing import Optional, Union

import numpy as np

__all__ = [
    "OBS", "ACT", "HELLO", "ACK", "ERR", "BYE", "END", "pack", "unpack", "pack_obs", "unpack_obs",
    "BernoulliInjector", "GilbertElliottInjector", "TraceInjector", "make_injector", "DelayedSender",
    "LOCALHOST",
]

OBS, ACT, HELLO, ACK, ERR, BYE, END = 1, 2, 3, 4, 5, 6, 7
_HEADER = struct.Struct("<2sBIId")
_MAGIC = b"DF"
LOCALHOST = ("127.0.0.1", "::1", "localhost")


def check_local(host: str) -> str:
    """``host`` if it is the loopback (the link never leaves this machine), else ``ValueError``."""
    if host not in LOCALHOST:
        raise ValueError(f"the remote link talks to localhost only (127.0.0.1 / ::1), got host {host!r}.")
    return "127.0.0.1" if host == "localhost" else host


def pack(kind: int, episode: int, seq: int, t_send: float, payload: bytes = b"") -> bytes:
    return _HEADER.pack(_MAGIC, kind, episode, seq, t_send) + payload


def unpack(data: bytes):
    """``(kind, episode, seq, t_send, payload)``; ``ValueError`` for a foreign packet."""
    if len(data) < _HEADER.size or data[:2] != _MAGIC:
        raise ValueError(f"not a defog packet ({len(data)} bytes)")
    magic, kind, episode, seq, t_send = _HEADER.unpack_from(data)
    return kind, episode, seq, t_send, data[_HEADER.size:]


def pack_obs(episode: int, seq: int, t_send: float, cumulative_reward: float, obs) -> bytes:
    obs = np.asarray(obs, dtype="<f4")
    return pack(OBS, episode, seq, t_send, struct.pack("<d", cumulative_reward) + obs.tobytes())


def unpack_obs(payload: bytes):
    """``(cumulative_reward, observation float32 array)``."""
    (cum,) = struct.unpack_from("<d", payload)
    return cum, np.frombuffer(payload[8:], dtype="<f4")


def pack_json(kind: int, obj) -> bytes:
    return pack(kind, 0, 0, 0.0, json.dumps(obj).encode())


class _Injector:
    rng: np.random.Generator
    mean_delay_s: float = 0.0

    def _delay(self) -> float:
        return float(self.rng.exponential(self.mean_delay_s)) if self.mean_delay_s > 0 else 0.0

    def decide(self, seq: int) -> Optional[float]:
        """Extra delay (s) of packet ``seq`` of an episode, ``None`` if it is lost."""
        raise NotImplementedError

    def reset(self) -> None:
        """A new episode starts."""


class BernoulliInjector(_Injector):
    """Each packet is lost with probability ``loss``; delivered ones get an exponential delay of
    mean ``mean_delay_ms`` (0: none)."""

    def __init__(self, loss: float = 0.0, mean_delay_ms: float = 0.0, seed: int = 0):
        if not 0.0 <= loss <= 1.0:
            raise ValueError(f"loss must be in [0, 1], got {loss}.")
        if mean_delay_ms < 0:
            raise ValueError(f"mean_delay_ms must be >= 0, got {mean_delay_ms}.")
        self.loss, self.mean_delay_s = float(loss), float(mean_delay_ms) / 1000.0
        self.rng = np.random.default_rng(seed)

    def decide(self, seq: int) -> Optional[float]:
        if seq == 0:
            return 0.0
        if self.rng.random() < self.loss:
            return None
        return self._delay()


class GilbertElliottInjector(_Injector):
    """Burst losses: a good and a bad state (``p_gb``: good -> bad, ``p_bg``: bad -> good per
    packet), loss probability ``loss_good`` / ``loss_bad`` in each; the stationary loss rate is
    ``(p_bg * loss_good + p_gb * loss_bad) / (p_gb + p_bg)``."""

    def __init__(self, p_gb: float, p_bg: float, loss_good: float = 0.0, loss_bad: float = 1.0,
                 mean_delay_ms: float = 0.0, seed: int = 0):
        for name, v in (("p_gb", p_gb), ("p_bg", p_bg), ("loss_good", loss_good), ("loss_bad", loss_bad)):
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {v}.")
        if p_gb + p_bg <= 0:
            raise ValueError("p_gb + p_bg must be > 0.")
        self.p_gb, self.p_bg, self.loss_good, self.loss_bad = p_gb, p_bg, loss_good, loss_bad
        self.mean_delay_s = float(mean_delay_ms) / 1000.0
        self.rng = np.random.default_rng(seed)
        self.bad = False

    @property
    def loss_rate(self) -> float:
        return (self.p_bg * self.loss_good + self.p_gb * self.loss_bad) / (self.p_gb + self.p_bg)

    def reset(self) -> None:
        self.bad = False

    def decide(self, seq: int) -> Optional[float]:
        if seq == 0:
            return 0.0
        self.bad = (self.rng.random() >= self.p_bg) if self.bad else (self.rng.random() < self.p_gb)
        if self.rng.random() < (self.loss_bad if self.bad else self.loss_good):
            return None
        return self._delay()


class TraceInjector(_Injector):
    """A recorded trace: one line per packet, its arrival time after sending in milliseconds, or
    ``lost`` / ``nan`` / ``inf`` for a packet that never arrived (``#`` starts a comment). The
    trace restarts at every episode and repeats when an episode is longer."""

    def __init__(self, path: Union[str, Path]):
        self.path = Path(path)
        values = []
        for n, line in enumerate(self.path.read_text().splitlines(), 1):
            line = line.split("#", 1)[0].strip()
            if not line:
                continue
            if line.lower() in ("lost", "nan", "inf", "-"):
                values.append(math.inf)
                continue
            try:
                v = float(line)
            except ValueError:
                raise ValueError(f"{self.path}:{n}: expected an arrival time in ms or 'lost', got {line!r}") from None
            if not v >= 0:
                raise ValueError(f"{self.path}:{n}: arrival time must be >= 0 ms, got {v}")
            values.append(v)
        if not values:
            raise ValueError(f"{self.path}: the trace holds no packets")
        self.values = values

    def decide(self, seq: int) -> Optional[float]:
        if seq == 0:
            return 0.0
        v = self.values[seq % len(self.values)]
        return None if math.isinf(v) else v / 1000.0


def make_injector(spec: str, seed: int = 0) -> _Injector:
    """``"bernoulli:LOSS[:DELAY_MS]"``, ``"ge:P_GB:P_BG[:LOSS_GOOD:LOSS_BAD[:DELAY_MS]]"`` or
    ``"trace:PATH"``."""
    kind, _, rest = spec.partition(":")
    try:
        if kind == "trace":
            return TraceInjector(rest)
        args = [float(x) for x in rest.split(":")] if rest else []
        if kind == "bernoulli" and 1 <= len(args) <= 2:
            return BernoulliInjector(*args, seed=seed)
        if kind == "ge" and len(args) in (2, 4, 5):
            return GilbertElliottInjector(*args, seed=seed)
    except ValueError as err:
        if kind == "trace" or "must" in str(err):
            raise
    raise ValueError(f"bad link spec {spec!r}: expected bernoulli:LOSS[:DELAY_MS], "
                     "ge:P_GB:P_BG[:LOSS_GOOD:LOSS_BAD[:DELAY_MS]] or trace:PATH")


class DelayedSender:
    """Sends packets at their due time (a heap; call :meth:`flush` often)."""

    def __init__(self, sock: socket.socket, address):
        self.sock, self.address = sock, address
        self._heap: list = []
        self._n = 0

    def send_at(self, due: float, data: bytes) -> None:
        heapq.heappush(self._heap, (due, self._n, data))
        self._n += 1

    def next_due(self) -> float:
        return self._heap[0][0] if self._heap else math.inf

    def flush(self, now: Optional[float] = None) -> None:
        now = time.monotonic() if now is None else now
        while self._heap and self._heap[0][0] <= now:
            _, _, data = heapq.heappop(self._heap)
            self.sock.sendto(data, self.address)

    def clear(self) -> None:
        self._heap.clear()
