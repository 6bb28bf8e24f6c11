"""Errors of the entry point are one line naming what is wrong and what it accepts (exit status 2),
before Hydra starts a run: unknown group options, misspelled keys, fields the method does not read."""
import pytest

pytest.importorskip("hydra")

from torchrl_defog.configs import METHODS  # noqa: E402
from torchrl_defog.hydra import main  # noqa: E402
from torchrl_defog.hydra.app import check_overrides  # noqa: E402


def one_line_error(capsys, *argv):
    with pytest.raises(SystemExit) as exc:
        main(list(argv))
    err = capsys.readouterr().err.strip()
    assert exc.value.code == 2 and "\n" not in err and err.startswith("defog-hydra: error: "), err
    return err


@pytest.mark.parametrize("argv, expected", [
    (["method=bc"], f"unknown method 'bc'; choose one of: {', '.join(METHODS)}"),
    (["-m", "method=defog,bc"], "unknown method 'bc'; choose one of: defog, dt"),
    (["preset=hopper-medium-tiny"], "unknown preset 'hopper-medium-tiny'; choose one of: breakout-expert, "),
    (["hydra/launcher=slurm"], "unknown hydra/launcher 'slurm'; choose one of: basic, defog_local, defog_slurm, "
                               "submitit_local, submitit_slurm"),
    (["experiment=figure4"], "unknown experiment 'figure4'; choose one of: figure3"),
])
def test_unknown_group_option(capsys, argv, expected):
    assert expected in one_line_error(capsys, *argv)


@pytest.mark.parametrize("argv, expected", [
    (["optim.lrr=1e-4"], "unknown key 'optim.lrr'; did you mean optim.lr? (optim has: grad_clip, lr, steps, "
                         "warmup_steps, weight_decay)"),
    (["sampler.drop=0.3"], "unknown key 'sampler.drop'; did you mean sampler.drop_rate?"),
    (["lr=1e-4"], "unknown key 'lr'"),  # the RunConfig name lives at optim.lr
    (["trainer.lr=1e-4"], "'trainer.lr': the trainer node follows the sections (method=NAME chooses it): set optim.lr"),
])
def test_misspelled_override(capsys, argv, expected):
    assert expected in one_line_error(capsys, *argv)


@pytest.mark.parametrize("argv, expected", [
    (["preset=tiny", "method=td3bc", "optim.lr=0.01"],
     "method 'td3bc' does not read optim.lr (set to 0.01, preset/default 0.0001): leave it at 0.0001 or choose a "
     "method that reads it: defog, dt"),
    (["preset=tiny", "method=dt", "sampler.drop_rate=0.3"],
     "method 'dt' does not read sampler.drop_rate (set to 0.3, preset/default 0.5): leave it at 0.5 or choose a "
     "method that reads it: defog, td3bc_masked"),
    (["preset=tiny", "method=defog", "td3bc.alpha=1.0"], "does not read td3bc.alpha (set to 1.0"),
    (["preset=tiny", "sampler.drop_rate=1.5"], "sampler.drop_rate must be in [0, 1], got 1.5"),
    (["preset=tiny", "per_method.defog=['optim.lrr=1']"], "per_method.defog: unknown key 'optim.lrr'"),
])
def test_field_the_method_does_not_read(capsys, argv, expected):
    assert expected in one_line_error(capsys, *argv)


def test_known_overrides_pass():
    assert check_overrides(["preset=tiny", "method=dt,td3bc", "optim.lr=1e-4", "drop_sweep.labels.dt=Vanilla DT",
                            "per_method.td3bc=['optim.steps=10']", "hydra/launcher=submitit_local",
                            "hydra.sweeper.max_batch_size=2", "preset=glob(*-base)", "+hydra.job.env_set={A: 1}"]) is None
