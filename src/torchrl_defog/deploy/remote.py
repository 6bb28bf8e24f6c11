"""The robot and the operator of ``defog remote``: a MuJoCo env and a DeFog controller in two
processes, talking UDP on localhost through a lossy, late link.

Robot (this process): steps the gymnasium env in real time, one control step every ``dt``
seconds. At step ``k`` it sends frame ``k`` (sequence number ``k``, nominal time, the true
cumulative reward before step ``k``) through an injector (Bernoulli, Gilbert-Elliott bursts or a
recorded trace) that drops it or sends it late, then waits for the action of step ``k`` until the
deadline (``dt`` or ``deadline_ms`` after the step's start). If it does not come in time the robot
applies the last action it received (the newest by step); a frame whose action misses the
deadline is, for that step, a dropped frame.

Operator (a child process): for every frame that arrives it computes the robot's current step
from the frame's timestamp, ``t = seq + floor((now - t_send) / dt)``, advances the controller
over the steps it heard nothing about (lost frames), and acts on the frame with age ``t - seq``
(its drop span) and the frame's cumulative reward; the reply is tagged ``t``. A frame older than
the newest one already used is ignored. It exits on the robot's ``bye`` or after ``idle_s``
seconds without a packet.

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

from .link import ACK, ACT, BYE, ERR, HELLO, OBS, DelayedSender, pack, pack_json, pack_obs, unpack, unpack_obs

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
                 idle_s: float = 30.0, max_packets: int = 10_000_000) -> dict:
    """Serves a robot on ``sock`` until ``bye`` or ``idle_s`` seconds of silence."""
    import torch

    stats = {"frames": 0, "stale": 0, "replies": 0, "skipped": 0, "ages": []}
    episode, last_t, newest, robot = None, -1, -1, None
    sock.settimeout(idle_s)
    for _ in range(max_packets):
        try:
            data, addr = sock.recvfrom(65536)
        except socket.timeout:
            stats["exit"] = "idle"
            return stats
        try:
            kind, ep, seq, t_send, payload = unpack(data)
        except ValueError:
            continue
        if kind == HELLO:
            import json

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
            continue
        if kind == BYE:
            stats["exit"] = "bye"
            return stats
        if kind != OBS or addr != robot:
            continue
        cum, obs = unpack_obs(payload)
        obs = torch.from_numpy(obs.copy())
        stats["frames"] += 1
        if ep != episode:
            if seq != 0:
                stats["stale"] += 1
                continue
            episode, last_t, newest = ep, 0, 0
            action = controller.reset(obs)
            t = 0
        else:
            if seq <= newest:
                stats["stale"] += 1
                continue
            t = max(seq + int(max(time.monotonic() - t_send, 0.0) // dt), last_t + 1)
            for _ in range(last_t + 1, t):   # steps with no frame: lost
                controller.act(None, 0.0)
                stats["skipped"] += 1
            action = controller.act(obs, 0.0, age=t - seq, cumulative_reward=cum)
            stats["ages"].append(t - seq)
            last_t, newest = t, seq
        sock.sendto(pack(ACT, episode, t, time.monotonic(), np.asarray(action, dtype="<f4").tobytes()), addr)
        stats["replies"] += 1
    stats["exit"] = "max_packets"
    return stats


def operator_main(checkpoint: str, port_pipe, *, dt: float, idle_s: float = 30.0, threads: int = 1,
                  fail_after: Optional[int] = None) -> None:
    """Child-process entry: loads ``checkpoint``, binds 127.0.0.1, sends its port (or an error)
    through ``port_pipe``, serves. ``fail_after`` (tests): exit silently after that many packets."""
    import torch

    torch.set_num_threads(threads)
    try:
        from .controller import DeFogController

        ctrl = DeFogController.from_checkpoint(checkpoint)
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

    def __init__(self, port: int, *, env: str, obs_dim: int, act_dim: int, handshake_s: float = 10.0):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.address = ("127.0.0.1", int(port))
        self.sender = DelayedSender(self.sock, self.address)
        self.act_dim = act_dim
        hello = pack_json(HELLO, {"env": env, "obs_dim": obs_dim, "act_dim": act_dim})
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
    return RemoteEpisode(ret=ret, steps=steps, on_time=on_time, frames_lost=lost, late_replies=late,
                         mean_sent_delay_ms=1000.0 * float(np.mean(delays)) if delays else 0.0)


def env_dt(env) -> float:
    """Control period of a gymnasium MuJoCo env (``env.unwrapped.dt``)."""
    dt = getattr(env.unwrapped, "dt", None)
    if dt is None or not math.isfinite(dt) or dt <= 0:
        raise ValueError("the env has no positive dt; pass --deadline-ms and --dt-ms")
    return float(dt)
