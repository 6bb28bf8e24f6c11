"""defog remote: packets, injectors, the robot / operator loops over UDP on localhost, failures."""
import json
import socket
import threading

import numpy as np
import pytest

from torchrl_defog.deploy import link as L
from torchrl_defog.deploy.remote import OperatorLost, RobotLink, run_operator, run_robot_episode


def test_packets_roundtrip():
    data = L.pack_obs(3, 17, 1.25, 42.5, np.arange(4, dtype=np.float32))
    kind, ep, seq, t, payload = L.unpack(data)
    assert (kind, ep, seq, t) == (L.OBS, 3, 17, 1.25)
    cum, obs = L.unpack_obs(payload)
    assert cum == 42.5 and obs.tolist() == [0.0, 1.0, 2.0, 3.0]
    with pytest.raises(ValueError, match="not a defog packet"):
        L.unpack(b"hello")


def test_injectors():
    b = L.BernoulliInjector(0.3, seed=0)
    d = [b.decide(k) for k in range(1, 20001)]
    assert abs(sum(x is None for x in d) / len(d) - 0.3) < 0.02
    assert b.decide(0) == 0.0                              # the reset frame is never lost
    bd = L.BernoulliInjector(0.0, mean_delay_ms=10.0, seed=0)
    assert abs(np.mean([bd.decide(k) for k in range(1, 20001)]) - 0.010) < 0.001
    ge = L.GilbertElliottInjector(0.05, 0.2, seed=0)
    d = [ge.decide(k) is None for k in range(1, 40001)]
    assert abs(np.mean(d) - ge.loss_rate) < 0.03           # 0.2 stationary
    runs = np.diff(np.flatnonzero(np.diff(np.r_[0, d, 0])))[::2]
    assert runs.mean() > 3                                   # bursts (mean 1 / p_bg = 5)
    with pytest.raises(ValueError, match="bad link spec"):
        L.make_injector("uniform:0.1")
    with pytest.raises(ValueError, match="loss must be in"):
        L.make_injector("bernoulli:1.5")
    with pytest.raises(ValueError, match="localhost only"):
        L.check_local("10.0.0.1")


def test_trace_injector(tmp_path):
    trace = tmp_path / "trace.txt"
    trace.write_text("# arrival ms after sending\n0\n3.5\nlost\n12\n")
    inj = L.make_injector(f"trace:{trace}")
    assert [inj.decide(k) for k in range(1, 6)] == [0.0035, None, 0.012, 0.0, 0.0035]
    trace.write_text("1\nsoon\n")
    with pytest.raises(ValueError, match=r"trace.txt:2: expected an arrival time in ms or 'lost', got 'soon'"):
        L.make_injector(f"trace:{trace}")


def _controller():
    import torch

    from torchrl_defog.deploy import DeFogController
    from torchrl_defog.modules import DeFogActor, make_defog_policy

    cfg = DeFogActor.default_config()
    cfg.n_embd, cfg.n_layer, cfg.n_head, cfg.n_inner = 16, 1, 1, 32
    torch.manual_seed(0)
    ctrl = DeFogController(make_defog_policy(DeFogActor(11, 3, cfg, max_drop_span=20).eval()), context_len=5)
    ctrl.target_return = 1000.0
    return ctrl


def _operator_thread(ctrl, dt, **kw):
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    out = {}
    th = threading.Thread(target=lambda: out.update(run_operator(ctrl, sock, dt=dt, **kw)), daemon=True)
    th.start()
    return sock, th, out


def test_robot_and_operator_over_udp():
    import gymnasium as gym

    env = gym.make("Hopper-v5")
    # a 4x slower clock than Hopper's 8 ms: the protocol is the same, and a loaded 2-core
    # machine still answers within the deadline (at 8 ms it fell to 9 of 40 on time under load)
    dt = 4 * env.unwrapped.dt
    ctrl = _controller()
    sock, th, stats = _operator_thread(ctrl, dt, env="hopper", idle_s=5.0)
    link = RobotLink(sock.getsockname()[1], env="hopper", obs_dim=11, act_dim=3)
    ep = run_robot_episode(link, env, L.BernoulliInjector(0.0), episode=1, seed=0, max_steps=40, dt=dt,
                           deadline_s=dt, operator_timeout_s=2.0)
    assert ep.steps >= 10 and ep.on_time >= 0.7 * ep.steps and ep.frames_lost == 0
    lossy = run_robot_episode(link, env, L.BernoulliInjector(0.5, seed=1), episode=2, seed=0, max_steps=40,
                              dt=dt, deadline_s=dt)
    # the operator acts at every step, also on lost frames (its clock, not the frames, drives it)
    assert lossy.frames_lost > 0 and lossy.on_time >= 0.7 * lossy.steps
    late = run_robot_episode(link, env, L.BernoulliInjector(0.0, mean_delay_ms=20.0, seed=2), episode=3, seed=0,
                             max_steps=40, dt=dt, deadline_s=dt)
    assert late.frames_lost == 0 and late.mean_sent_delay_ms > 0
    link.close()
    th.join(5)
    # lost frames advanced the controller as spans, late frames arrived with ages from their seq
    assert stats["exit"] == "bye" and stats["ticks_without_frame"] > 0 and max(stats["ages"]) >= 1
    sock.close()
    env.close()


class _EndlessEnv:
    """A robot that never falls (the episode outlasts the operator)."""

    def reset(self, seed=None):
        return np.zeros(11, dtype=np.float32), {}

    def step(self, action):
        return np.zeros(11, dtype=np.float32), 1.0, False, False, {}


def test_operator_lost_and_refused():
    import gymnasium as gym

    env = gym.make("Hopper-v5")
    dt = env.unwrapped.dt
    # nobody listening
    free = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    free.bind(("127.0.0.1", 0))
    port = free.getsockname()[1]
    free.close()
    with pytest.raises(OperatorLost, match=r"no operator answered on 127.0.0.1:\d+ within 0.5 s"):
        RobotLink(port, env="hopper", obs_dim=11, act_dim=3, handshake_s=0.5)
    # an operator for another env
    sock, th, _ = _operator_thread(_controller(), dt, env="walker2d", idle_s=2.0)
    with pytest.raises(ValueError, match="operator refused the robot: the operator's checkpoint is for env 'walker2d'"):
        RobotLink(sock.getsockname()[1], env="hopper", obs_dim=11, act_dim=3)
    th.join(5)
    sock.close()
    # an operator that dies after a few packets: the robot times out and says so
    sock, th, _ = _operator_thread(_controller(), dt, env="hopper", idle_s=2.0, max_packets=6)
    link = RobotLink(sock.getsockname()[1], env="hopper", obs_dim=11, act_dim=3)
    with pytest.raises(OperatorLost, match=r"the operator sent no action for 0.3 s"):
        run_robot_episode(link, _EndlessEnv(), L.BernoulliInjector(0.0), episode=1, seed=0, max_steps=1000, dt=dt,
                          deadline_s=dt, operator_timeout_s=0.3)
    link.close()
    th.join(5)
    sock.close()
    env.close()


def test_defog_remote_cli(tiny_checkpoint, tmp_path):
    from torchrl_defog.cli import main

    out = tmp_path / "remote"
    rc = main(["remote", f"DeFog={tiny_checkpoint}", "--loss", "0", "0.5", "--delay-ms", "16", "--episodes", "1",
               "--max-steps", "25", "--out", str(out)])
    assert rc == 0
    rows = json.loads((out / "remote.json").read_text())
    assert [r["link"] for r in rows] == ["bernoulli:0", "bernoulli:0.5", "bernoulli:0:16"]
    assert rows[1]["measured_loss"] > 0 and rows[2]["measured_delay_ms"] > 0
    assert (out / "remote.png").stat().st_size > 0 and (out / "remote.csv").exists()


def test_defog_remote_cli_bad_checkpoint(tmp_path, capsys):
    from torchrl_defog.cli import main

    assert main(["remote", f"DeFog={tmp_path / 'nope.pt'}", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "defog remote: error: checkpoint" in err and "nope.pt" in err


def test_defog_remote_cli_with_predictor(tiny_checkpoint, tmp_path, capsys):
    from torchrl_defog.cli import main
    from torchrl_defog.modules import DynamicsModel

    dyn = DynamicsModel(11, 3, hidden=16, depth=1).save(tmp_path / "dynamics.pt")
    out = tmp_path / "remote"
    rc = main(["remote", f"DeFog={tiny_checkpoint}", "--predictor", str(dyn), "--loss", "0.5", "--delay-ms", "16",
               "--episodes", "1", "--max-steps", "25", "--out", str(out)])
    assert rc == 0
    rows = json.loads((out / "remote.json").read_text())
    assert [r["link"] for r in rows] == ["bernoulli:0.5", "bernoulli:0:16"]
    assert all(r["predictor"] == str(dyn) and r["zero_span"] is False for r in rows)
    capsys.readouterr()
    # a predictor for another env: the operator refuses it, naming both sizes
    bad = DynamicsModel(17, 6, hidden=8, depth=1).save(tmp_path / "walker.pt")
    assert main(["remote", f"DeFog={tiny_checkpoint}", "--predictor", str(bad), "--loss", "0", "--delay-ms",
                 "--episodes", "1", "--max-steps", "5", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "operator could not load" in err and "observations of size 17" in err and "observations of size 11" in err
    assert main(["remote", f"DeFog={tiny_checkpoint}", "--predictor", str(tmp_path / "nope.pt"), "--out",
                 str(out)]) == 2
    assert "predictor" in capsys.readouterr().err
    assert main(["remote", f"DeFog={tiny_checkpoint}", "--zero-span", "--out", str(out)]) == 2
    assert "needs --predictor" in capsys.readouterr().err
