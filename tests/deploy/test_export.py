"""defog export: a file torch alone runs, with the eager controller's actions."""
import json
import subprocess
import sys
import textwrap

import pytest
import torch

from torchrl_defog.deploy import DeFogController
from torchrl_defog.deploy.controller import episode_actions

# the robot side: torch only (torchrl, tensordict, transformers and the project are blocked)
ROBOT = textwrap.dedent('''
    import sys, json
    class Block:
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in ("torchrl", "tensordict", "transformers", "torchrl_defog", "gymnasium"):
                raise ImportError("blocked on the robot side: " + name)
    sys.meta_path.insert(0, Block())
    import torch
    path, episode, out = sys.argv[1:4]
    extra = {"defog.json": ""}
    step = torch.export.load(path, extra_files=extra).module()
    meta = json.loads(extra["defog.json"])
    ep = torch.load(episode, weights_only=True)
    state = [torch.zeros(s["shape"], dtype=getattr(torch, s["dtype"])) for s in meta["state"]]
    actions = []
    with torch.inference_mode():
        for t in range(ep["obs"].shape[0]):
            start = torch.tensor([t == 0])
            res = step(ep["obs"][t:t + 1], ep["delivered"][t:t + 1] | start, ep["age"][t:t + 1],
                       ep["reward"][t:t + 1], start, torch.tensor([ep["target"]]), torch.tensor([float("nan")]),
                       *state)
            actions.append(res[0][0])
            state = res[1:]
    torch.save(torch.stack(actions), out)
    print(json.dumps(sorted(m for m in sys.modules if m.split(".")[0] in ("torchrl", "tensordict", "transformers"))))
''')


def _episode(T=30, seed=0):
    g = torch.Generator().manual_seed(seed)
    delivered = torch.rand(T, generator=g) > 0.5
    delivered[0] = True
    age = torch.where(delivered, torch.randint(0, 3, (T,), generator=g), torch.zeros(T, dtype=torch.long))
    age = torch.minimum(age, torch.arange(T))
    return {"obs": torch.randn(T, 11, generator=g), "delivered": delivered, "age": age,
            "reward": torch.rand(T, generator=g) * 3, "target": 3600.0}


def _dynamics_file(tmp_path, obs_dim=11, act_dim=3, seed=0):
    from torchrl_defog.modules import DynamicsModel

    torch.manual_seed(seed)
    return DynamicsModel(obs_dim, act_dim, hidden=32, depth=2).save(tmp_path / f"dynamics_{obs_dim}.pt")


@pytest.mark.parametrize("predictor", [False, True])
def test_export_runs_with_torch_only(tiny_checkpoint, tmp_path, predictor):
    """The file alone (with --predictor: the dynamics model inside, filling frames) gives the
    eager controller's actions in a process that cannot import torchrl or the project."""
    from torchrl_defog.cli import main

    out = tmp_path / "policy.pt2"
    dyn = _dynamics_file(tmp_path) if predictor else None
    assert main(["export", str(tiny_checkpoint), "--out", str(out), *(["--predictor", str(dyn)] if dyn else [])]) == 0
    ep = _episode()
    torch.save(ep, tmp_path / "ep.pt")
    res = subprocess.run([sys.executable, "-c", ROBOT, str(out), str(tmp_path / "ep.pt"), str(tmp_path / "a.pt")],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]
    assert json.loads(res.stdout.strip().splitlines()[-1]) == []
    robot = torch.load(tmp_path / "a.pt", weights_only=True)
    ctrl = DeFogController.from_checkpoint(tiny_checkpoint, predictor=dyn)
    eager = episode_actions(ctrl, ep["obs"], ep["reward"], ep["delivered"], ep["target"], ages=ep["age"])
    torch.testing.assert_close(robot, eager, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("fmt", ["program", "torchscript"])
def test_load_exported_batched(tiny_checkpoint, tmp_path, fmt):
    from torchrl_defog.deploy import export_policy, load_exported

    meta = export_policy(tiny_checkpoint, tmp_path / "p.pt2", batch_size=3, format=fmt)
    assert meta["format"] == fmt and meta["batch_size"] == 3 and meta["env"] == "hopper"
    pol = load_exported(tmp_path / "p.pt2")
    ctrl = DeFogController.from_checkpoint(tiny_checkpoint)
    g = torch.Generator().manual_seed(1)
    obs = torch.randn(12, 3, 11, generator=g)
    delivered = torch.rand(12, 3, generator=g) > 0.4
    a, b = [pol.reset(obs[0], 3600.0)], [ctrl.reset(obs[0], 3600.0)]
    for t in range(1, 12):
        a.append(pol.act(obs[t], 1.0, delivered=delivered[t]))
        b.append(ctrl.act(obs[t], 1.0, delivered=delivered[t]))
    torch.testing.assert_close(torch.stack(a), torch.stack(b), atol=1e-5, rtol=1e-5)
    with pytest.raises(ValueError, match=r"exported for 3 robot\(s\), got 2"):
        pol.reset(obs[0, :2], 3600.0)
    with pytest.raises(ValueError, match=r"age must be >= 0"):
        pol.act(obs[1], 1.0, age=-1)


@pytest.mark.parametrize("fmt", ["program", "torchscript"])
def test_exported_predictor_matches_eager(tiny_checkpoint, tmp_path, fmt):
    """Lost frames, late ones (ages past the 17 actions kept too), two robots: the file's
    actions and estimates are the eager controller's."""
    from torchrl_defog.deploy import export_policy, load_exported

    dyn = _dynamics_file(tmp_path)
    meta = export_policy(tiny_checkpoint, tmp_path / "p.pt2", batch_size=2, format=fmt, predictor=dyn)
    assert meta["format"] == fmt and meta["predictor"]["observation_dim"] == 11
    assert [s["name"] for s in meta["state"]][-2:] == ["sent_actions", "estimate"]
    pol = load_exported(tmp_path / "p.pt2")
    ctrl = DeFogController.from_checkpoint(tiny_checkpoint, predictor=dyn)
    g = torch.Generator().manual_seed(2)
    T = 30
    obs = torch.randn(T, 2, 11, generator=g)
    delivered = torch.rand(T, 2, generator=g) > 0.5
    age = torch.randint(0, 4, (T, 2), generator=g)
    delivered[4:25], delivered[25] = False, True   # a blackout, then
    age[25] = torch.tensor([0, 20])   # row 1: a frame older than the actions kept (17), rolled through 17
    age = torch.minimum(age, torch.arange(T).unsqueeze(1))
    a, b = [pol.reset(obs[0], 3600.0)], [ctrl.reset(obs[0], 3600.0)]
    for t in range(1, T):
        a.append(pol.act(obs[t], 1.0, delivered=delivered[t], age=age[t]))
        b.append(ctrl.act(obs[t], 1.0, delivered=delivered[t], age=age[t]))
        torch.testing.assert_close(pol.estimate, ctrl.estimate, atol=1e-5, rtol=1e-5)
        if t == 25:
            assert ctrl.drop_span.tolist() == pol.drop_span.tolist() == [0, 20]
    torch.testing.assert_close(torch.stack(a), torch.stack(b), atol=1e-5, rtol=1e-5)
    assert ctrl.clamped_ages == 1


def test_export_cli_bad_predictor(tiny_checkpoint, tmp_path, capsys):
    from torchrl_defog.cli import main

    dyn = _dynamics_file(tmp_path, obs_dim=17, act_dim=6)
    assert main(["export", str(tiny_checkpoint), "--out", str(tmp_path / "p.pt2"), "--predictor", str(dyn)]) == 2
    err = capsys.readouterr().err
    assert "defog export: error:" in err and "observations of size 17" in err and "observations of size 11" in err
    assert not (tmp_path / "p.pt2").exists()
    assert main(["export", str(tiny_checkpoint), "--out", str(tmp_path / "p.pt2"), "--zero-span"]) == 2
    assert "needs a predictor" in capsys.readouterr().err


def test_export_bad_file(tmp_path):
    from torchrl_defog.deploy import load_exported

    bad = tmp_path / "x.pt2"
    bad.write_bytes(b"not a policy")
    with pytest.raises(ValueError, match="not a policy written by defog export"):
        load_exported(bad)


def test_export_cli_bad_checkpoint(tmp_path, capsys):
    from torchrl_defog.cli import main

    assert main(["export", str(tmp_path / "missing.pt"), "--out", str(tmp_path / "p.pt2")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "defog export: error:" in err[0] and "missing.pt" in err[0]
    assert not (tmp_path / "p.pt2").exists()


@pytest.mark.slow
@pytest.mark.skipif(not (__import__("shutil").which("g++") or __import__("shutil").which("c++")),
                    reason="AOTInductor needs a C++ compiler")
def test_aoti_package_matches_eager(tmp_path):
    """--format aoti (compiled, the fast one): same actions as the eager controller (~10 s)."""
    from torchrl_defog.deploy import export_policy, load_exported
    from torchrl_defog.modules import OnlineDeFogActor, make_defog_policy

    cfg = OnlineDeFogActor.default_config()
    cfg.n_embd, cfg.n_layer, cfg.n_head, cfg.n_inner = 16, 1, 1, 32
    torch.manual_seed(0)
    ctrl = DeFogController(make_defog_policy(OnlineDeFogActor(11, 3, cfg, max_drop_span=8).eval()), context_len=5)
    assert export_policy(ctrl, tmp_path / "p.pt2", batch_size=2, format="aoti")["format"] == "aoti"
    pol = load_exported(tmp_path / "p.pt2")
    g = torch.Generator().manual_seed(1)
    obs, d = torch.randn(10, 2, 11, generator=g), torch.rand(10, 2, generator=g) > 0.4
    a, b = [pol.reset(obs[0], 100.0)], [ctrl.reset(obs[0], 100.0)]
    for t in range(1, 10):
        a.append(pol.act(obs[t], 1.0, delivered=d[t], age=int(t % 2)))
        b.append(ctrl.act(obs[t], 1.0, delivered=d[t], age=int(t % 2)))
    torch.testing.assert_close(torch.stack(a), torch.stack(b), atol=1e-5, rtol=1e-5)


@pytest.mark.slow
@pytest.mark.skipif(not (__import__("shutil").which("g++") or __import__("shutil").which("c++")),
                    reason="AOTInductor needs a C++ compiler")
def test_aoti_package_with_predictor_matches_eager(tmp_path):
    """--format aoti with a predictor (the torch.while_loop of the fill compiled too, ~40-80 s)."""
    from torchrl_defog.deploy import export_policy, load_exported
    from torchrl_defog.modules import DeFogActor, DynamicsModel, make_defog_policy

    cfg = DeFogActor.default_config()
    cfg.n_embd, cfg.n_layer, cfg.n_head, cfg.n_inner = 16, 1, 1, 32
    torch.manual_seed(0)
    ctrl = DeFogController(make_defog_policy(DeFogActor(11, 3, cfg, max_drop_span=8).eval()), context_len=5,
                           predictor=DynamicsModel(11, 3, hidden=32, depth=2))
    assert export_policy(ctrl, tmp_path / "p.pt2", batch_size=2, format="aoti")["format"] == "aoti"
    pol = load_exported(tmp_path / "p.pt2")
    g = torch.Generator().manual_seed(1)
    obs, d = torch.randn(12, 2, 11, generator=g), torch.rand(12, 2, generator=g) > 0.4
    a, b = [pol.reset(obs[0], 100.0)], [ctrl.reset(obs[0], 100.0)]
    for t in range(1, 12):
        age = torch.tensor([t % 3, min(t, 4)])
        a.append(pol.act(obs[t], 1.0, delivered=d[t], age=age))
        b.append(ctrl.act(obs[t], 1.0, delivered=d[t], age=age))
    torch.testing.assert_close(torch.stack(a), torch.stack(b), atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(pol.estimate, ctrl.estimate, atol=1e-5, rtol=1e-5)
