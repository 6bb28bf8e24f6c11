"""The robot and the operator of ``defog remote``: a MuJoCo env and a DeFog controller in two
processes, talking UDP on localhost through a lossy, late link.

Robot (this process): steps the gymnasium env in real time, one control step every ``dt``
seconds. At step ``k`` it sends frame ``k`` (sequence number ``k``, nominal time, the true
cumulative reward before step ``k``) through an injector (Bernoulli, Gilbert-Elliott bursts or a
recorded trace) that drops it or sends it late, then waits for the action of step ``k`` until the
deadline (``dt`` or ``deadline_ms`` after the step's start). If it does not come in time the robot
applies the last action it received (the newest by step); a frame whose action misses the
deadline is, for that step, a dropped frame.

Operator (a child process): keeps the robot's control clock (aligned on the nominal time of
frame 0 of the episode; one clock on one host) and acts once per step: on the newest frame that
arrived since the last step, with age ``t - seq`` from its sequence number (its drop span) and
its cumulative reward, or on nothing (a lost frame: the held frame, a growing span). The reply
is tagged ``t``; a frame older than one already received is ignored. It exits on the robot's
``bye`` or after ``idle_s`` seconds without a packet.

Both sockets are bound to 127.0.0.1; every loop that sends is bounded by the episode length (the
robot) or by the packets received (the operator, which only replies).
"""
from __future__ import annotations

import math
import socket
import time
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from .link import ACK, ACT, BYE, END, ERR, HELLO, OBS, DelayedSender, pack, pack_json, pack_obs, unpack, unpack_obs

__all__ = ["OperatorLost", "RemoteEpisode", "run_operator", "run_robot_episode", "operator_main", "RobotLink"]


class OperatorLost(RuntimeError):
    """The operator process stopped answering (handshake or replies timed out)."""


@dataclass
class RemoteEpisode:
    ret: float
    steps: int
    on_time: int                 # steps whose own action arrived before the deadline
    frames_lost: int             # frames the injector dropped
    mean_sent_delay_ms: float    # mean injected delay of the frames that were sent
    late_replies: int = 0        # replies that came after their step's deadline
    extra: dict = field(default_factory=dict)


# -- operator ------------------------------------------------------------------------------------
def run_operator(controller, sock: socket.socket, *, dt: float, env: Optional[str] = None,
                 idle_s: float = 30.0, max_packets: int = 10_000_000, margin_s: Optional[float] = None,
                 max_steps: int = 100_000) -> dict:
    """Serves a robot on ``sock`` until ``bye`` or ``idle_s`` seconds of silence.

    The operator keeps its own control clock, aligned on the nominal time of frame 0 of each
    episode: at tick ``t`` (``margin_s`` after the robot's step ``t`` starts) it acts once, on the
    newest frame that arrived (age ``t - seq``, the frame's cumulative reward) or, when none
    arrived since the last tick, on nothing (a lost frame: the controller holds and the span
    grows), and sends the action tagged ``t``. So the policy acts at every step on a stale
    observation, as in the paper's evaluation; a tick the operator falls behind on is skipped
    (counted) and the robot holds its last action there. Bounded: at most ``max_steps`` ticks
    per episode (or the robot's own, from its hello), one reply per tick, ``max_packets``
    packets, and an episode whose frames stop for ``idle_s`` ends."""
    import json

    import torch

    margin = min(0.001, dt / 4) if margin_s is None else float(margin_s)
    stats = {"frames": 0, "stale": 0, "replies": 0, "skipped": 0, "ages": [], "ticks_without_frame": 0}
    robot, episode, active = None, None, False
    t0 = last_t = newest = 0
    pending = None        # newest frame since the last tick: (seq, obs, cum)
    last_frame = time.monotonic()
    steps_cap = max_steps

    def reply(t: int, action) -> None:
        sock.sendto(pack(ACT, episode, t, time.monotonic(), np.asarray(action, dtype="<f4").tobytes()), robot)
        stats["replies"] += 1

    for _ in range(max_packets):
        now = time.monotonic()
        if active and (last_t + 1 >= steps_cap or now - last_frame > idle_s):
            active = False
        if active:
            due = t0 + (last_t + 1) * dt + margin
            if now >= due:
                t = max(last_t + 1, int((now - margin - t0) // dt))
                for _s in range(last_t + 1, t):          # fell behind: those ticks are missed
                    controller.act(None, 0.0)
                    stats["skipped"] += 1
                if pending is not None:
                    seq, obs, cum = pending
                    action = controller.act(obs, 0.0, age=t - seq, cumulative_reward=cum)
                    stats["ages"].append(t - seq)
                    newest, pending = seq, None
                else:
                    action = controller.act(None, 0.0)
                    stats["ticks_without_frame"] += 1
                reply(t, action)
                last_t = t
                continue
            sock.settimeout(max(due - now, 1e-4))
        else:
            sock.settimeout(idle_s)
        try:
            data, addr = sock.recvfrom(65536)
        except socket.timeout:
            if not active:
                stats["exit"] = "idle"
                return stats
            continue
        try:
            kind, ep, seq, t_send, payload = unpack(data)
        except ValueError:
            continue
        if kind == HELLO:
            hello = json.loads(payload.decode())
            problem = None
            if env is not None and hello.get("env") and str(hello["env"]).lower() != str(env).lower():
                problem = f"the operator's checkpoint is for env {env!r}, the robot runs {hello['env']!r}"
            elif int(hello.get("obs_dim", controller.obs_dim)) != controller.obs_dim:
                problem = (f"the operator's policy expects observations of size {controller.obs_dim}, "
                           f"the robot sends {hello['obs_dim']}")
            sock.sendto(pack_json(ERR if problem else ACK, {"error": problem} if problem else
                                  {"obs_dim": controller.obs_dim, "act_dim": controller.act_dim}), addr)
            robot = addr
            steps_cap = min(max_steps, int(hello.get("max_steps", max_steps)))
            continue
        if kind == BYE:
            stats["exit"] = "bye"
            return stats
        if kind == END and ep == episode:
            active = False
            continue
        if kind != OBS or addr != robot:
            continue
        stats["frames"] += 1
        cum, obs = unpack_obs(payload)
        obs = torch.from_numpy(obs.copy())
        last_frame = time.monotonic()
        if ep != episode:
            if seq != 0:
                stats["stale"] += 1
                continue
            episode, active, t0, last_t, newest, pending = ep, True, t_send, 0, 0, None
            reply(0, controller.reset(obs))
        elif seq <= (pending[0] if pending is not None else newest):
            stats["stale"] += 1          # older than a frame already received
        else:
            pending = (seq, obs, cum)
    stats["exit"] = "max_packets"
    return stats


def operator_main(checkpoint: str, port_pipe, *, dt: float, idle_s: float = 30.0, threads: int = 1,
                  fail_after: Optional[int] = None, predictor: Optional[str] = None, zero_span: bool = False) -> None:
    """Child-process entry: loads ``checkpoint`` (and the dynamics model ``predictor``, a
    ``dynamics.pt`` path, that fills lost and late frames), binds 127.0.0.1, sends its port (or
    an error) through ``port_pipe``, serves. ``fail_after`` (tests): exit silently after that
    many packets."""
    import torch

    torch.set_num_threads(threads)
    try:
        from .controller import DeFogController

        ctrl = DeFogController.from_checkpoint(checkpoint, predictor=predictor, zero_span=zero_span)
    except Exception as err:  # noqa: BLE001 - reported to the robot side
        port_pipe.send(("error", f"{type(err).__name__}: {err}"))
        return
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    port_pipe.send(("port", sock.getsockname()[1]))
    try:
        run_operator(ctrl, sock, dt=dt, env=ctrl.env, idle_s=idle_s,
                     max_packets=fail_after if fail_after is not None else 10_000_000)
    finally:
        sock.close()


# -- robot ---------------------------------------------------------------------------------------
class RobotLink:
    """The robot's socket, bound to 127.0.0.1, talking to an operator on 127.0.0.1:``port``."""

    def __init__(self, port: int, *, env: str, obs_dim: int, act_dim: int, handshake_s: float = 10.0,
                 max_steps: Optional[int] = None):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.address = ("127.0.0.1", int(port))
        self.sender = DelayedSender(self.sock, self.address)
        self.act_dim = act_dim
        hello = pack_json(HELLO, {"env": env, "obs_dim": obs_dim, "act_dim": act_dim,
                                  **({} if max_steps is None else {"max_steps": int(max_steps)})})
        deadline = time.monotonic() + handshake_s
        for _ in range(max(int(handshake_s / 0.2), 1)):   # bounded retries
            self.sock.sendto(hello, self.address)
            self.sock.settimeout(0.2)
            try:
                data, _ = self.sock.recvfrom(65536)
                kind, *_, payload = unpack(data)
            except (socket.timeout, ConnectionRefusedError, ValueError):
                if time.monotonic() > deadline:
                    break
                continue
            if kind == ACK:
                return
            if kind == ERR:
                import json

                self.close()
                raise ValueError(f"operator refused the robot: {json.loads(payload.decode())['error']}")
        self.close()
        raise OperatorLost(f"no operator answered on 127.0.0.1:{port} within {handshake_s:.1f} s "
                           "(is the operator process running?)")

    def close(self) -> None:
        try:
            self.sock.sendto(pack(BYE, 0, 0, 0.0), self.address)
        except OSError:
            pass
        self.sock.close()


def run_robot_episode(link: RobotLink, env, injector, *, episode: int, seed: int, max_steps: int,
                      dt: float, deadline_s: float, operator_timeout_s: float = 2.0) -> RemoteEpisode:
    """One real-time episode of the gymnasium ``env`` through ``link``."""
    sock, sender = link.sock, link.sender
    sender.clear()
    injector.reset()
    obs, _ = env.reset(seed=seed)
    held = np.zeros(link.act_dim, dtype=np.float32)
    held_tag = -1
    ret, cum, on_time, lost, late = 0.0, 0.0, 0, 0, 0
    delays = []
    last_reply = time.monotonic()
    t0 = time.monotonic()
    steps = 0

    def pump(until: float, want: Optional[int]):
        """Flush due packets and take replies until ``until`` or the action for step ``want``."""
        nonlocal held, held_tag, last_reply, late
        got = False
        while True:
            now = time.monotonic()
            sender.flush(now)
            if got or now >= until:
                return got
            sock.settimeout(max(min(until, sender.next_due()) - now, 1e-4))
            try:
                data, _ = sock.recvfrom(65536)
                kind, ep, tag, _, payload = unpack(data)
            except (socket.timeout, ValueError):
                continue
            except ConnectionRefusedError:
                continue
            if kind != ACT or ep != episode:
                continue
            last_reply = time.monotonic()
            if tag > held_tag:
                held, held_tag = np.frombuffer(payload, dtype="<f4").copy(), tag
            if want is not None and tag == want:
                got = True
            elif want is not None and tag < want:
                late += 1

    for k in range(max_steps):
        start = t0 + k * dt
        pump(start, None)                      # real-time pacing; late packets still flow
        delay = injector.decide(k)
        if delay is None:
            lost += 1
        else:
            delays.append(delay)
            sender.send_at(start + delay, pack_obs(episode, k, start, cum, obs))
        if pump(start + deadline_s, k):
            on_time += 1
        if time.monotonic() - last_reply > operator_timeout_s:
            raise OperatorLost(f"the operator sent no action for {operator_timeout_s:.1f} s "
                               f"(episode {episode}, step {k}): it stopped or crashed")
        obs, reward, terminated, truncated, _ = env.step(held)
        ret += float(reward)
        cum += float(reward)
        steps = k + 1
        if terminated or truncated:
            break
    sock.sendto(pack(END, episode, steps, time.monotonic()), link.address)
    return RemoteEpisode(ret=ret, steps=steps, on_time=on_time, frames_lost=lost, late_replies=late,
                         mean_sent_delay_ms=1000.0 * float(np.mean(delays)) if delays else 0.0)


def env_dt(env) -> float:
    """Control period of a gymnasium MuJoCo env (``env.unwrapped.dt``)."""
    dt = getattr(env.unwrapped, "dt", None)
    if dt is None or not math.isfinite(dt) or dt <= 0:
        raise ValueError("the env has no positive dt; pass --deadline-ms and --dt-ms")
    return float(dt)
