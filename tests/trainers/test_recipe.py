import os
import subprocess
import sys

import pytest
import torch

from torchrl_defog.configs import get_preset
from torchrl_defog.trainers import OfflineTrainer, load_checkpoint
from torchrl_defog.trainers.recipe import load_agent, train_run


def _cfg(root, **kw):
    return get_preset("tiny", dataset_root=str(root), logger="none", **kw)


def _policy_equal(a, b):
    sa, sb = load_checkpoint(a)["policy_state"], load_checkpoint(b)["policy_state"]
    assert sa.keys() == sb.keys()
    return all(torch.equal(sa[k], sb[k]) for k in sa)


def test_two_stages_freeze_trunk(tiny_dataset_root, tmp_path):
    out = train_run(_cfg(tiny_dataset_root), tmp_path / "run", progress=False)
    main, final = load_checkpoint(out["main"]), load_checkpoint(out["final"])
    assert main["step"] == 20 and final["step"] == 30
    changed = {k for k in main["policy_state"] if not torch.equal(main["policy_state"][k], final["policy_state"][k])}
    assert changed, "the finetune stage changed nothing"
    # only the drop-span embedding and the action head move in the freeze-trunk stage
    assert all(("drop_span" in k) or ("action_layer" in k) for k in changed), sorted(changed)
    ck = load_checkpoint(out["checkpoint"])
    assert ck["trainer"]["stage"] == "finetune"
    assert ck["trainer"]["sampler"] is not None
    # the sampler switched to the finetune drop rate
    assert ck["config"]["finetune_drop_rate"] == 0.8


def test_dt_baseline_has_no_drop_span_input(tiny_dataset_root, tmp_path):
    out = train_run(_cfg(tiny_dataset_root, method="dt"), tmp_path / "dt", progress=False)
    agent = load_agent(out["final"])
    assert "drop_span" not in [k if isinstance(k, str) else k[-1] for k in agent.policy.in_keys]
    assert load_checkpoint(out["final"])["step"] == 20  # no finetune stage for DT


#: a train-time rate per trajectory (window) in both stages: its mask draws resume exactly too
RANDOM_RATES = dict(drop_rate_range=(0.0, 1.0), finetune_drop_rate_range=(0.5, 1.0), drop_rate_window=4)


def _predictor(root, path):
    """A small dynamics model of the tiny dataset (random weights, the data's normalisation)."""
    from torchrl_defog.data import load_dataset
    from torchrl_defog.modules import DynamicsModel

    data = load_dataset("defog/hopper/medium-v0", root=str(root))
    torch.manual_seed(0)
    model = DynamicsModel(data["observation"].shape[-1], data["action"].shape[-1], hidden=8, depth=1,
                          ensemble_size=2)
    model.set_normalisation(data["observation"], data["next", "observation"])
    model.save(path)
    return str(path)


@pytest.mark.parametrize("extra", [{}, RANDOM_RATES, "predicted"], ids=["constant", "random_rate", "predicted_fills"])
@pytest.mark.parametrize("stop_at", [12, 25])  # in the main stage / in the finetune stage
def test_resume_equals_uninterrupted(tiny_dataset_root, tmp_path, monkeypatch, stop_at, extra):
    """Bit for bit, also when stopped between two mask re-draws (every 5 steps): the predicted
    fills of the mask under way are computed again on resume, the same frames as before."""
    if extra == "predicted":
        extra = dict(predictor=_predictor(tiny_dataset_root, tmp_path / "dynamics.pt"))
    ref = train_run(_cfg(tiny_dataset_root, **extra), tmp_path / "ref", progress=False)

    real_step = OfflineTrainer.next_batch
    fired = {"done": False}

    def interrupting(self):
        if self.step == stop_at and not fired["done"]:
            fired["done"] = True
            raise KeyboardInterrupt
        return real_step(self)

    monkeypatch.setattr(OfflineTrainer, "next_batch", interrupting)
    part = train_run(_cfg(tiny_dataset_root, **extra), tmp_path / "part", progress=False)
    assert part.get("interrupted")
    assert load_checkpoint(part["checkpoint"])["trainer"]["step"] == stop_at
    with pytest.raises(FileExistsError, match="resume"):
        train_run(_cfg(tiny_dataset_root, **extra), tmp_path / "part", progress=False)
    resumed = train_run(_cfg(tiny_dataset_root, **extra), tmp_path / "part", resume=True, progress=False)
    assert _policy_equal(ref["final"], resumed["final"])
    assert _policy_equal(ref["main"], resumed["main"])


def test_bad_inputs(tiny_dataset_root, tmp_path):
    with pytest.raises(FileNotFoundError, match="resume"):
        train_run(_cfg(tiny_dataset_root), tmp_path / "nothing", resume=True, progress=False)
    with pytest.raises(ValueError, match="walker2d|Walker2d"):
        # a Hopper dataset with a Walker2d config
        train_run(_cfg(tiny_dataset_root, env="walker2d", dataset="defog/hopper/medium-v0"),
                  tmp_path / "x", progress=False)
    with pytest.raises(ValueError, match="holds no policy"):
        from torchrl_defog.trainers import save_checkpoint

        save_checkpoint(tmp_path / "junk.pt", {"foo": 1})
        load_agent(tmp_path / "junk.pt")


def test_ddp_two_processes_gloo(tiny_dataset_root, tmp_path):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [
        sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
        "-m", "torchrl_defog.cli", "train", "--preset", "tiny", "--dataset-root", str(tiny_dataset_root),
        "--logger", "none", "--out", str(tmp_path / "ddp"), "--no-progress",
        "--steps", "6", "--finetune-steps", "4", "--checkpoint-every", "0",
    ]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    final = load_checkpoint(tmp_path / "ddp" / "final.pt")
    assert final["step"] == 10
    assert final["distributed"] == {"world_size": 2, "params_in_sync": True, "masks_differ": True}


def test_deterministic_head_with_dtloss(tiny_dataset_root, tmp_path):
    # DTLoss returns "loss" (not "loss_*"): the trainer must sum it
    out = train_run(_cfg(tiny_dataset_root, head="deterministic", steps=6, finetune_steps=4),
                    tmp_path / "det", progress=False)
    assert load_checkpoint(out["final"])["step"] == 10
    agent = load_agent(out["final"])
    assert type(agent.policy.module[0].module).__name__ == "DeFogActor"
