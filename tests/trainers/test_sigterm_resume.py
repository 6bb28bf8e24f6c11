"""SIGTERM (a scheduler, ``timeout``, a container stop) in the middle of a step of each stage:
``defog train`` finishes the step, saves, exits with 143, and ``--resume`` ends bit-identical
(weights, optimiser, sampler, RNG, logs) to a run that was never interrupted. Ctrl-C likewise (130).

The signal is sent from inside the step (after the loss, before backward: the batch is drawn and
the dropout masks have consumed the RNG), where an interruption raised on the spot would save a
state no straight run ever has."""
import os
import signal

import pytest

from torchrl_defog.cli import main as defog
from torchrl_defog.trainers import OfflineTrainer, load_checkpoint, recipe

from ._same_state import assert_same_state

ONLINE = ["--online-steps", "4", "--online-updates-per-rollout", "2", "--eval-max-steps", "30",
          "--online-buffer-size", "5", "--online-frames-per-batch", "10"]


def _args(root, out, extra=()):
    return ["train", "--preset", "tiny", "--dataset-root", str(root), "--out", str(out), "--no-progress",
            "--logger", "csv", "--log-every", "1", "--checkpoint-every", "4", *extra]


def _signal_mid_step(monkeypatch, at_step: int, sig=signal.SIGTERM):
    """Send ``sig`` to this process in the loss of the step that starts at ``at_step``, once."""
    fired = []

    class Signalling(OfflineTrainer):
        def __init__(self, *a, **kw):
            super().__init__(*a, **kw)
            self.register_op("post_loss", self._signal)

        def _signal(self, tr, loss_td):
            if tr.step == at_step and not fired:
                fired.append(tr.step)
                os.kill(os.getpid(), sig)

    monkeypatch.setattr(recipe, "OfflineTrainer", Signalling)
    return fired


def _logs(out):
    return {str(p.relative_to(out)): p.read_text() for p in sorted((out / "logs").rglob("*.csv"))
            if p.name != "steps_per_s.csv"}  # wall-clock timing differs between any two runs


@pytest.mark.parametrize("at_step, stage, extra, sig", [
    (7, "main", (), signal.SIGTERM),
    (19, "main", (), signal.SIGTERM),  # the last main step: the resumed run switches to freeze-trunk
    (24, "finetune", (), signal.SIGTERM),
    (31, "online", ONLINE, signal.SIGTERM),  # between the two updates of the first collection
    (12, "main", (), signal.SIGINT),  # Ctrl-C: the same, exit status 130
], ids=["main", "main-last-step", "freeze-trunk", "online", "ctrl-c"])
def test_signal_mid_step_then_resume_equals_a_straight_run(tiny_dataset_root, tmp_path, monkeypatch, capsys,
                                                           at_step, stage, extra, sig):
    ref, out = tmp_path / "ref", tmp_path / "run"
    assert defog(_args(tiny_dataset_root, ref, extra)) == 0

    fired = _signal_mid_step(monkeypatch, at_step, sig)
    code = defog(_args(tiny_dataset_root, out, extra))
    assert fired == [at_step]
    assert code == (143 if sig == signal.SIGTERM else 130)
    assert f"interrupted: checkpoint saved to {out / 'checkpoint.pt'} (continue with --resume)" in capsys.readouterr().out
    ck = load_checkpoint(out / "checkpoint.pt")
    assert ck["trainer"]["step"] == at_step + 1  # the step under way was finished, no other
    assert ck["trainer"]["stage"] == stage
    assert not (out / "final.pt").exists() and not (out / ".lock").exists()
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # the command restored the handlers
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler

    monkeypatch.setattr(recipe, "OfflineTrainer", OfflineTrainer)
    assert defog(_args(tiny_dataset_root, out, [*extra, "--resume"])) == 0
    for name in ("final.pt", "main.pt"):
        assert_same_state(load_checkpoint(ref / name)["policy_state"], load_checkpoint(out / name)["policy_state"], name)
    assert_same_state(load_checkpoint(ref / "checkpoint.pt")["trainer"], load_checkpoint(out / "checkpoint.pt")["trainer"],
           "trainer state")  # optimiser, sampler, RNG, hooks (the online buffer and its history)
    assert _logs(ref) == _logs(out)
