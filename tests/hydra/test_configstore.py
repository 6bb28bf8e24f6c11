"""register(): the DeFog configs in TorchRL's ConfigStore groups, trainers and options made from the
registries, idempotent; the core package never imports Hydra."""
import ast
import dataclasses
from pathlib import Path

import pytest

pytest.importorskip("hydra")

from hydra import compose, initialize_config_module  # noqa: E402
from hydra.core.config_store import ConfigStore  # noqa: E402

import torchrl_defog  # noqa: E402
from torchrl_defog.configs import METHODS, PRESETS, RunConfig  # noqa: E402
from torchrl_defog.hydra import FIELD_PATHS, register, run_config, trainer_config_class  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]


def _names(group):
    return {n[: -len(".yaml")] for n in ConfigStore.instance().list(group)}


def test_groups_in_torchrl_store_and_idempotent():
    assert register() is register() is ConfigStore.instance()
    assert {"frame_drop", "frame_delay", "step_counter", "target_return"} <= _names("transform")  # beside TorchRL's
    assert {"frame_drop", "random", "slice"} <= _names("sampler")
    assert {"defog", "transition", "tensordict"} <= _names("replay_buffer")
    assert {"defog_actor", "online_defog_actor", "defog_transformer", "mlp"} <= _names("network")
    assert {"defog_policy"} <= _names("model") and {"dt", "online_dt", "sac"} <= _names("loss")
    assert {"bernoulli", "markov"} <= _names("drop_process")
    assert set(METHODS) <= _names("trainer") and {"sac", "td3"} <= _names("trainer")
    assert _names("method") == set(METHODS) and _names("preset") == set(PRESETS)


def test_trainer_configs_are_the_fields_each_method_reads():
    cfg = RunConfig()
    for name, method in METHODS.items():
        fields = {f.name for f in dataclasses.fields(trainer_config_class(name))}
        assert fields - {"method", "out_dir", "resume", "progress", "_target_", "_convert_"} == method.all_reads(cfg) - {"method"}


def test_a_registered_method_gets_its_trainer(monkeypatch):
    from torchrl_defog._registry import METHOD_REGISTRY
    from torchrl_defog.trainers.algorithms import DTMethod, register_method

    class WideDT(DTMethod):
        name = "wide_dt"

    register_method(WideDT())
    try:
        register()
        assert "wide_dt" in _names("trainer") and "wide_dt" in _names("method")
        with initialize_config_module("torchrl_defog.hydra.conf", version_base="1.3"):
            cfg = compose("defog", ["preset=tiny", "method=wide_dt"])
        assert run_config(cfg)[0].method == "wide_dt"
    finally:  # leave the store as the other tests expect it
        from torchrl_defog.hydra import store

        METHOD_REGISTRY.unregister("wide_dt")
        for group in ("trainer", "method"):
            ConfigStore.instance().repo[group].pop("wide_dt.yaml", None)
        store._stored.discard("trainer:wide_dt")


def test_every_preset_option_is_the_preset():
    with initialize_config_module("torchrl_defog.hydra.conf", version_base="1.3"):
        for name in ("tiny", "hopper-medium-base", "walker2d-expert", "breakout-expert-small"):
            assert run_config(compose("defog", [f"preset={name}"]))[0] == PRESETS[name]


def test_field_paths_cover_runconfig_and_the_docs():
    assert set(FIELD_PATHS) == {f.name for f in dataclasses.fields(RunConfig)} - {"method"}
    docs = (ROOT / "docs" / "guides" / "hydra.md").read_text()  # every section key; the rest keep their own names
    missing = [p for p in FIELD_PATHS.values() if "." in p and f"`{p}`" not in docs]
    assert not missing, f"docs/guides/hydra.md lacks {missing}"


def test_core_package_never_imports_hydra():
    pkg = Path(torchrl_defog.__file__).parent
    offenders = []
    for path in pkg.rglob("*.py"):
        if "hydra" in path.relative_to(pkg).parts:
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):  # relative: ``from ..hydra import`` is ours
                names = [("torchrl_defog." if node.level else "") + (node.module or "")]
            else:
                continue
            offenders += [f"{path.relative_to(pkg)}: {n}" for n in names
                          if n.split(".")[0] in ("hydra", "omegaconf", "hydra_plugins", "submitit")
                          or n.startswith("torchrl_defog.hydra")]
    assert offenders == []
