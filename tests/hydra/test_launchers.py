"""The launcher and experiment configs compose: defog_slurm validates as the submitit Slurm executor
the launcher builds (its sbatch script), figure3 is the nine base settings x every method x 3 seeds."""
import os

import pytest

pytest.importorskip("hydra")
submitit = pytest.importorskip("submitit")

from hydra import compose, initialize_config_module  # noqa: E402
from hydra.core.global_hydra import GlobalHydra  # noqa: E402
from hydra.core.override_parser.types import Glob  # noqa: E402
from hydra.types import RunMode  # noqa: E402
from hydra.utils import instantiate  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402

import torchrl_defog.hydra  # noqa: E402,F401
from torchrl_defog.configs import METHODS  # noqa: E402


def _compose(*overrides):
    with initialize_config_module("torchrl_defog.hydra.conf", version_base="1.3"):
        cfg = compose("defog", list(overrides), return_hydra_config=True)
        presets = GlobalHydra.instance().config_loader().get_group_options("preset")
    return cfg, presets


def test_defog_slurm_builds_a_valid_sbatch_script(tmp_path, monkeypatch):
    fake = tmp_path / "bin"
    fake.mkdir()
    (fake / "srun").write_text("#!/bin/sh\n")
    (fake / "srun").chmod(0o755)  # submitit only looks for it; nothing is submitted
    monkeypatch.setenv("PATH", f"{fake}{os.pathsep}{os.environ['PATH']}")
    cfg, _ = _compose("hydra/launcher=defog_slurm", "hydra.launcher.partition=cpu", f"hydra.sweep.dir={tmp_path / 'sw'}",
                      "experiment=figure3")
    launcher = instantiate(cfg.hydra.launcher)
    assert type(launcher).__name__ == "SlurmLauncher"
    # the executor the launcher builds in launch(): unknown parameters would raise here
    from hydra_plugins.hydra_submitit_launcher.config import BaseQueueConf

    params = dict(launcher.params)
    executor = submitit.AutoExecutor(cluster="slurm", folder=params.pop("submitit_folder"),
                                     slurm_max_num_timeout=params.pop("max_num_timeout"))
    base = set(OmegaConf.structured(BaseQueueConf).keys())
    executor.update_parameters(**{k if k in base else f"slurm_{k}": v for k, v in params.items()})
    script = executor._executor._make_submission_file_text("python -u -m submitit.core._submit x", "uid")
    for line in ("#SBATCH --cpus-per-task=1", "#SBATCH --partition=cpu", "#SBATCH --time=1440", "#SBATCH --mem=8GB",
                 "#SBATCH --job-name=defog"):
        assert line in script, line
    assert executor._executor.parameters["array_parallelism"] == 64 and executor._executor.max_num_timeout == 3


def test_figure3_is_the_grid_of_results_md():
    cfg, presets = _compose("experiment=figure3")
    assert cfg.hydra.mode == RunMode.MULTIRUN and cfg.drop_sweep.enabled and cfg.collect_missing
    params = cfg.hydra.sweeper.params
    chosen = Glob(include=["*-base"]).filter(presets)
    assert sorted(chosen) == sorted(f"{e}-{lv}-base" for e in ("halfcheetah", "hopper", "walker2d")
                                    for lv in ("expert", "medium", "medium-replay"))
    assert params.preset == "glob(*-base)" and params.method == "glob(*)" and params.seed == "0,1,2"
    assert Glob(include=["*"]).filter(list(METHODS)) == sorted(METHODS)
    assert list(cfg.per_method.td3bc) == ["optim.steps=3000"]
