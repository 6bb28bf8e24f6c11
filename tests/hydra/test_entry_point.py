"""python -m torchrl_defog.hydra: the same run as `defog train` for the same settings (config.json
text, every tensor of final.pt), in Hydra's run directory, which the command's trainer finds and
skips when run again; the TorchRL-style override paths map onto RunConfig fields."""
import subprocess
import sys

import pytest

pytest.importorskip("hydra")

import torch  # noqa: E402
from hydra import compose, initialize_config_module  # noqa: E402

from torchrl_defog.cli import main as defog  # noqa: E402
from torchrl_defog.configs import get_preset  # noqa: E402
from hydra.core.config_store import ConfigStore  # noqa: E402
from hydra.utils import instantiate  # noqa: E402

from torchrl_defog.hydra import run_config  # noqa: E402

ConfigStore.instance().store(name="defog_trainer_only", node={"defaults": [{"trainer": "defog"}, "_self_"]})


def hydra_cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "torchrl_defog.hydra", *args], cwd=cwd, capture_output=True,
                          text=True, timeout=300)


def same_payload(a, b, where="final.pt"):
    if isinstance(a, torch.Tensor):
        assert isinstance(b, torch.Tensor) and a.dtype == b.dtype and torch.equal(a, b), where
    elif isinstance(a, dict):
        assert sorted(a) == sorted(b), where
        for k in a:
            same_payload(a[k], b[k], f"{where}[{k!r}]")
    else:
        assert a == b, where


def test_bit_identical_to_defog_train_and_a_rerun_skips(hopper_data, tmp_path):
    root = hopper_data[0]
    # one thread in both processes (intra-op threads change float sums); not part of the run dir's name
    args = ["preset=tiny", "method=dt", "seed=2", "optim.lr=1e-4", "optim.steps=8", "num_threads=1",
            f"replay_buffer.dataset_root={root}"]
    r = hydra_cli(*args, cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    run = tmp_path / "outputs" / "tiny" / "dt" / "seed2" / "optim.lr-1e-4,optim.steps-8"  # Hydra's run dir
    assert defog(["train", "--preset", "tiny", "--method", "dt", "--seed", "2", "--lr", "1e-4", "--steps", "8",
                  "--num-threads", "1", "--dataset-root", str(root), "--out", str(tmp_path / "cli"), "--no-progress"]) == 0
    assert (run / "config.json").read_text() == (tmp_path / "cli" / "config.json").read_text()
    same_payload(torch.load(run / "final.pt", weights_only=True), torch.load(tmp_path / "cli" / "final.pt", weights_only=True))
    assert (run / ".hydra" / "overrides.yaml").is_file() and ": trained" in (run / "defog.log").read_text()

    # what the rerun of the command does, through TorchRL's trainer group: the finished run is skipped
    with initialize_config_module("torchrl_defog.hydra.conf", version_base="1.3"):
        cfg = compose("defog", args[:-1] + [f"replay_buffer.dataset_root={root}"])
    trainer = instantiate(cfg.trainer, out_dir=str(run))
    assert type(trainer).__name__ == "MethodTrainer" and trainer.status() == "finished"
    mtime = (run / "final.pt").stat().st_mtime_ns
    assert trainer.train()["status"] == "skipped" and (run / "final.pt").stat().st_mtime_ns == mtime
    # trainer=dt on its own: its fields are RunConfig's defaults (preset only gives the unread ones)
    other = instantiate(compose_trainer("trainer=dt", "trainer.preset=tiny").trainer, out_dir=str(run))
    assert other.cfg.batch_size == 32 and other.cfg.drop_rate == 0.5
    with pytest.raises(ValueError, match=r"holds another run: batch_size \(8 there, 32 here\)"):
        other.train()  # the run directory of another run is refused, naming the fields


def compose_trainer(*overrides):
    """A ``trainer=<method>`` config of TorchRL's trainer group, composed on its own."""
    from hydra import initialize

    with initialize(version_base="1.3", config_path=None):
        return compose("defog_trainer_only", list(overrides))


def test_override_paths_map_onto_runconfig():
    overrides = ["preset=hopper-medium-small", "method=defog", "seed=4", "optim.lr=3e-4", "replay_buffer.batch_size=16",
                 "sampler.markov_drop=[0.2,0.9]", "finetune.train=[action_head]", "finetune.drop_rate=0.9",
                 "network.hidden=32", "env.target_return=3000", "eval.drop_rates=[0.0,0.5]", "logger.backend=none",
                 "td3bc.alpha=2.5", "online.steps=10", "online.lr=null"]
    with initialize_config_module("torchrl_defog.hydra.conf", version_base="1.3"):
        cfg = compose("defog", overrides, return_hydra_config=True)
    run, reset = run_config(cfg)
    want = get_preset("hopper-medium-small", seed=4, lr=3e-4, batch_size=16, markov_drop=(0.2, 0.9),
                      finetune_train=("action_head",), finetune_drop_rate=0.9, hidden=32, target_return=3000.0,
                      eval_drop_rates=(0.0, 0.5), logger="none", online_steps=10, online_lr=None)
    assert run == want and reset == []
    assert cfg.hydra.run.dir.endswith("hopper-medium-small/defog/seed4/env.target_return-3000,eval.drop_rates-[0.0,0.5],"
                                      "finetune.drop_rate-0.9,finetune.train-[action_head],"
                                      "network.hidden-32,online.lr-null,online.steps-10,optim.lr-3e-4,"
                                      "replay_buffer.batch_size-16,sampler.markov_drop-[0.2,0.9],td3bc.alpha-2.5")


def test_collect_missing_collects_once_and_waits_for_another_job(tmp_path, monkeypatch):
    import threading

    from torchrl_defog import datasets
    from torchrl_defog.hydra.app import _ensure_dataset

    run = get_preset("tiny", dataset_root=str(tmp_path))
    target = tmp_path / "defog" / "hopper" / "medium-v0"
    calls = []

    def collect(env, level, **kw):
        calls.append((env, level, kw["seed"], kw["out"]))
        threading.Timer(0.2, lambda: target.mkdir(parents=True)).start()  # the other job's dataset appears
        raise FileExistsError("another `defog collect` is writing it")

    monkeypatch.setattr(datasets, "collect_dataset", collect)
    _ensure_dataset(run, poll_s=0.05)
    assert target.is_dir() and calls == [("hopper", "medium", 0, str(tmp_path))]
    _ensure_dataset(run)  # there: nothing collected
    assert len(calls) == 1
