"""Methods and env families as registry objects: every setting honoured or refused, a new method
or family in one file (this one), TD3+BC honouring the run's device / precision / compile /
init_from and the shared drop schedule."""
import math
import warnings

import pytest
import torch

from torchrl_defog.configs import METHODS, RunConfig, get_preset
from torchrl_defog.families import EnvFamily, family_for, get_family, register_family
from torchrl_defog.trainers import load_checkpoint
from torchrl_defog.trainers import recipe
from torchrl_defog.trainers.algorithms import (
    DROP_FIELDS, FINETUNE_FIELDS, ONLINE_FIELDS, SEQUENCE_FIELDS, TD3BC_FIELDS, MainStage, Method, get_method,
    register_method,
)
from torchrl_defog.trainers.recipe import load_agent, train_run

BUILTIN = ("defog", "dt", "td3bc", "td3bc_masked")

#: a valid value away from the tiny preset's for every method-specific field
CHANGED = {
    "hidden": 32, "n_layer": 2, "n_head": 2, "context_len": 6, "dropout": 0.2, "head": "deterministic",
    "max_drop_span": 8, "timestep_embedding": True, "max_timestep": 512, "rtg_scale": 10.0, "batch_size": 4,
    "lr": 3e-3, "weight_decay": 0.0, "warmup_steps": 2, "grad_clip": 1.0,
    "drop_rate": 0.3, "drop_rate_start": 0.0, "markov_drop": (0.2, 0.9), "max_delay": 2,
    "drop_rate_range": (0.0, 1.0), "drop_rate_window": 20, "finetune_drop_rate_range": (0.2, 0.9),
    "predictor": "dynamics.pt",
    "finetune_steps": 3, "finetune_drop_rate": 0.5, "finetune_train": ("drop_span",),
    "online_steps": 3, "online_updates_per_rollout": 7, "online_rollouts": 2, "online_buffer_size": 9,
    "online_target_return": 999.0, "online_target_scale": 3.0, "online_drop_rate": 0.1, "online_lr": 5e-4,
    "online_env": "walker2d", "online_frames_per_batch": 11,
    "td3bc_alpha": 1.0, "td3bc_tau": 0.01, "td3bc_policy_noise": 0.1, "td3bc_noise_clip": 0.3,
    "td3bc_policy_freq": 3, "td3bc_gamma": 0.9, "td3bc_lr": 1e-3, "td3bc_hidden": 8, "td3bc_batch_size": 16,
}
SPECIFIC = SEQUENCE_FIELDS | DROP_FIELDS | FINETUNE_FIELDS | ONLINE_FIELDS | TD3BC_FIELDS


def test_the_change_table_covers_every_method_specific_field():
    assert set(CHANGED) == set(SPECIFIC)
    tiny = get_preset("tiny")
    assert all(getattr(tiny, k) != v for k, v in CHANGED.items())


@pytest.mark.parametrize("method", BUILTIN)
@pytest.mark.parametrize("field", sorted(SPECIFIC))
def test_every_method_reads_or_refuses_every_field(method, field):
    m = get_method(method)
    try:
        cfg = get_preset("tiny", method=method, **{field: CHANGED[field]})
    except ValueError as err:  # a combination refused when the config is made
        assert field == "online_steps" and not m.supports_online, err
        assert f"got method {method!r}" in str(err)
        return
    if field in m.reads:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # a field of a stage that is off only warns
            m.check_fields(cfg)
    else:
        with pytest.raises(ValueError, match=rf"^method {method!r} does not read {field} \(set to "):
            m.check_fields(cfg)


def test_idle_stage_fields_warn_and_preset_values_pass():
    with pytest.warns(UserWarning, match=r"'dt': online_lr set but its stage is off"):
        get_method("dt").check_fields(get_preset("tiny", method="dt", online_lr=5e-4))
    with pytest.warns(UserWarning, match=r"finetune_drop_rate set but its stage is off"):
        get_method("defog").check_fields(get_preset("tiny", finetune_steps=0, finetune_drop_rate=0.3))
    # a preset's own values are never refused, whatever the method: the preset carries them
    for name in ("hopper-medium-base", "walker2d-expert", "breakout-expert-small"):
        for method in BUILTIN if "breakout" not in name else ("defog", "dt"):
            get_method(method).check_fields(get_preset(name, method=method))
    # without a preset, the baseline is RunConfig's defaults
    get_method("dt").check_fields(RunConfig(method="dt"))
    with pytest.raises(ValueError, match="'td3bc' does not read lr"):
        get_method("td3bc").check_fields(RunConfig(method="td3bc", lr=0.5))


def test_refusal_happens_before_anything_is_written(tmp_path, capsys):
    from torchrl_defog.cli import main

    with pytest.raises(ValueError, match="'dt' does not read markov_drop"):
        train_run(get_preset("tiny", method="dt", markov_drop=(0.2, 0.9)), tmp_path / "py", progress=False)
    assert not (tmp_path / "py").exists()
    rc = main(["train", "--preset", "tiny", "--method", "td3bc", "--set", "markov_drop=0.2,0.9",
               "--out", str(tmp_path / "cli"), "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "method 'td3bc' does not read markov_drop" in err[0]
    assert not (tmp_path / "cli").exists()


def test_registries_name_the_methods_and_families():
    assert tuple(METHODS) == BUILTIN
    assert [get_method(n).name for n in METHODS] == list(BUILTIN)
    assert family_for("hopper").name == "mujoco" and family_for("ALE/Seaquest-v5").name == "atari"
    assert family_for("some-gym-env-v0").name == "mujoco"  # the default family
    with pytest.raises(ValueError, match=r"unknown method 'nope'; registered: \['defog', 'dt'"):
        get_method("nope")
    with pytest.raises(ValueError, match="already registered"):
        register_method(get_method("dt"))


# -- TD3+BC honours the run's settings -----------------------------------------------------------
def _td3(root, **kw):
    kw = {"method": "td3bc", "steps": 4, "td3bc_hidden": 16, "td3bc_batch_size": 16, **kw}
    return get_preset("tiny", dataset_root=str(root), logger="none", **kw)


@pytest.fixture
def trainers(monkeypatch):
    """Every OfflineTrainer train_run builds, to read its device, precision, compile flag and buffer."""
    made = []

    class Recording(recipe.OfflineTrainer):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            made.append(self)

    monkeypatch.setattr(recipe, "OfflineTrainer", Recording)
    return made


def test_td3bc_honours_device_and_precision_and_refuses_compile(tiny_dataset_root, tmp_path, trainers, device):
    cfg = _td3(tiny_dataset_root, device=str(device), precision="bf16", allow_slow_precision=True, steps=2)
    out = train_run(cfg, tmp_path / "run", progress=False)
    tr = trainers[-1]
    assert tr.device == device and tr.precision == "bf16"
    assert all(p.device.type == device.type for p in tr.loss_module.parameters())
    assert tr.replay_buffer.sampler.drop_mask.device.type == device.type
    assert load_checkpoint(out["final"])["step"] == 2
    # compile does not reach TorchRL's functional calls of the MLPs: refused, not silently eager
    with pytest.raises(ValueError, match="compile does not apply to method 'td3bc'"):
        _td3(tiny_dataset_root, compile=True)
    # precision="auto" is fp32 for TD3+BC (small MLPs, a precision-sensitive TD target)
    train_run(_td3(tiny_dataset_root, steps=1), tmp_path / "auto", progress=False)
    assert trainers[-1].precision == "fp32"


def test_td3bc_honours_init_from(tiny_dataset_root, tmp_path):
    first = train_run(_td3(tiny_dataset_root), tmp_path / "a", progress=False)
    # steps=0: the run is its init_from weights, exactly
    again = train_run(_td3(tiny_dataset_root, steps=0, init_from=str(first["final"])), tmp_path / "b",
                      progress=False)
    a, b = load_checkpoint(first["final"])["policy_state"], load_checkpoint(again["final"])["policy_state"]
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    # trained on from there, the target networks start from the loaded actor too
    on = train_run(_td3(tiny_dataset_root, steps=2, init_from=str(first["final"])), tmp_path / "c", progress=False)
    assert load_checkpoint(on["final"])["step"] == 2
    with pytest.raises(ValueError, match="other model sizes: hidden 16 there, 8 here"):
        train_run(_td3(tiny_dataset_root, td3bc_hidden=8, init_from=str(first["final"])), tmp_path / "d",
                  progress=False)


@pytest.mark.parametrize("setting, check", [
    (dict(markov_drop=(0.2, 0.9)), lambda s: type(s.process).__name__ == "MarkovDrop"),
    (dict(drop_rate_start=0.0, drop_rate=0.8), lambda s: type(s._schedule).__name__ == "LinearDropRate"),
    (dict(max_delay=2), lambda s: s.max_delay == 2),
    (dict(drop_rate_range=(0.1, 0.6)), lambda s: type(s.process).__name__ == "RandomRateDrop" and s.process.high == 0.6),
    (dict(drop_rate=0.3), lambda s: math.isclose(float(s.process.drop_rate), 0.3)),
])
def test_td3bc_masked_honours_the_drop_schedule(tiny_dataset_root, tmp_path, trainers, setting, check):
    train_run(_td3(tiny_dataset_root, method="td3bc_masked", steps=1, **setting), tmp_path / "m", progress=False)
    assert check(trainers[-1].replay_buffer.sampler), setting
    # clean TD3+BC reads none of it: refused
    with pytest.raises(ValueError, match=f"'td3bc' does not read ({'|'.join(setting)}) "):
        train_run(_td3(tiny_dataset_root, **setting), tmp_path / "clean", progress=False)


# -- a new method in one file ---------------------------------------------------------------------
class BehaviourCloning(Method):
    """Plain behaviour cloning on the DT trunk: no return-to-go conditioning in the loss beyond the
    trunk's input, MSE on actions, Adam without warm-up, clipping or weight decay."""

    name = "bc_test"
    reads = SEQUENCE_FIELDS - {"weight_decay", "warmup_steps", "grad_clip"}

    def validate(self, cfg):
        if cfg.head != "deterministic":
            raise ValueError(f"method 'bc_test' needs head='deterministic', got {cfg.head!r}")

    def model_kwargs(self, cfg, family, stats):
        return family.model_kwargs(cfg, stats)

    def build_policy(self, cfg, family, stats, model_kwargs):
        return family.sequence_policy(cfg, stats, model_kwargs, drop_span_key=None)

    def build(self, run):
        from torchrl_defog.data import make_defog_buffer

        cfg = run.cfg
        run.loss = run.family.sequence_loss(cfg, run.policy, run.stats)
        run.buffer = make_defog_buffer(run.data, context_len=cfg.context_len, batch_size=cfg.batch_size,
                                       drop_rate=0.0, seed=cfg.seed)
        run.optimizer = torch.optim.Adam(run.loss.parameters(), lr=cfg.lr)

    def stages(self, cfg):
        return [MainStage()]

    def inference_policy(self, cfg, policy):
        from torchrl_defog.modules import DeFogInferenceWrapper

        return DeFogInferenceWrapper(policy, inference_context=cfg.context_len)


@pytest.fixture
def bc_method():
    from torchrl_defog._registry import METHOD_REGISTRY

    method = register_method(BehaviourCloning())
    yield method
    METHOD_REGISTRY.unregister(method.name)


def test_a_new_method_is_one_file(tiny_dataset_root, tmp_path, bc_method, capsys):
    from torchrl_defog.cli import main
    from torchrl_defog.eval import evaluate_drop_rates

    assert "bc_test" in METHODS
    cfg = get_preset("tiny", method="bc_test", head="deterministic", dataset_root=str(tiny_dataset_root),
                     logger="none")
    out = train_run(cfg, tmp_path / "bc", progress=False)
    assert {p.name for p in (tmp_path / "bc").glob("*.pt")} == {"checkpoint.pt", "main.pt", "offline.pt", "final.pt"}
    agent = load_agent(out["final"])
    assert agent.step == 20 and type(agent.inference).__name__ == "DeFogInferenceWrapper"
    sweep = evaluate_drop_rates(agent.inference, "hopper", drop_rates=[0.0, 0.8], episodes=1, max_steps=10,
                                progress=False, agent="bc")
    assert [r["episodes"] for r in sweep.summary()] == [1, 1]
    with pytest.raises(ValueError, match="'bc_test' does not read warmup_steps"):
        train_run(cfg.replace(warmup_steps=1), tmp_path / "bad", progress=False)
    with pytest.raises(ValueError, match="needs head='deterministic'"):
        get_preset("tiny", method="bc_test")
    rc = main(["train", "--preset", "tiny", "--method", "bc_test", "--head", "deterministic", "--dataset-root",
               str(tiny_dataset_root), "--logger", "none", "--steps", "3", "--out", str(tmp_path / "cli"),
               "--no-progress"])
    assert rc == 0 and load_checkpoint(tmp_path / "cli" / "final.pt")["step"] == 3


# -- a new env family in one file -----------------------------------------------------------------
class ToyHopper(EnvFamily):
    """Hopper under another name, with its own reference scores (0 .. 1000) and an eval env
    factory of its own: everything else borrowed from the MuJoCo family."""

    name = "toy_test"
    supports_online = False

    def __init__(self):
        self.inner = get_family("mujoco")
        self.factory_calls = 0

    def owns(self, env):
        return env == "toyhopper"

    def env_entry(self, env):
        from torchrl_defog.datasets.registry import EnvEntry

        return EnvEntry("toyhopper", "Hopper-v5", 0.0, 1000.0)

    def load_data(self, cfg):
        return self.inner.load_data(cfg)

    def model_kwargs(self, cfg, stats):
        return self.inner.model_kwargs(cfg, stats)

    def sequence_policy(self, cfg, stats, model_kwargs, *, drop_span_key):
        return self.inner.sequence_policy(cfg, stats, model_kwargs, drop_span_key=drop_span_key)

    def sequence_loss(self, cfg, policy, stats):
        return self.inner.sequence_loss(cfg, policy, stats)

    def env_factory(self, env):
        def make(env_seeds):
            from torchrl.envs import GymEnv, SerialEnv

            self.factory_calls += 1
            envs = SerialEnv(len(env_seeds), lambda: GymEnv("Hopper-v5"))
            envs.set_seed(int(env_seeds[0]))
            return envs

        return make

    def probe_dims(self, env, stats):
        return 11, 3


@pytest.fixture
def toy_family():
    from torchrl_defog._registry import FAMILY_REGISTRY

    family = register_family(ToyHopper())
    yield family
    FAMILY_REGISTRY.unregister(family.name)


def test_a_new_env_family_is_one_file(tiny_dataset_root, tmp_path, toy_family):
    from torchrl_defog.eval import evaluate_drop_rates
    from torchrl_defog.eval.eval_cmd import check_agent_env

    assert family_for("toyhopper") is toy_family and family_for("hopper").name == "mujoco"
    cfg = get_preset("tiny", env="toyhopper", dataset="defog/hopper/medium-v0", method="dt",
                     dataset_root=str(tiny_dataset_root), logger="none", steps=4)
    out = train_run(cfg, tmp_path / "toy", progress=False)
    agent = load_agent(out["final"])
    check_agent_env(agent, "toyhopper")
    with pytest.raises(ValueError, match=r"trained on 'toyhopper' \(toy_test\) and cannot act in 'Hopper-v5' \(mujoco\)"):
        check_agent_env(agent, "hopper")
    sweep = evaluate_drop_rates(agent.inference, "toyhopper", drop_rates=[0.0, 0.5], episodes=1, max_steps=10,
                                progress=False)
    assert toy_family.factory_calls >= 1  # the family's eval env, not the gymnasium default
    for row in sweep.episodes:  # normalised with the family's reference scores
        assert math.isclose(row["normalized"], row["return"] / 10.0, rel_tol=1e-9, abs_tol=1e-9)
    with pytest.raises(ValueError, match="online stage .* not supported for toy_test envs"):
        cfg.replace(online_steps=2)


# -- files written before the reshape still load ----------------------------------------------------
OLD = __import__("pathlib").Path(__file__).parent.parent / "fixtures" / "pre_reshape"


def test_pre_reshape_checkpoints_and_configs_load():
    from tensordict import TensorDict

    for method in ("defog", "td3bc"):
        cfg = RunConfig.from_dict(__import__("json").loads((OLD / method / "config.json").read_text()))
        assert cfg.method == method and cfg.preset is None  # the field did not exist then
        agent = load_agent(OLD / method / "final.pt")
        assert agent.cfg.to_dict() == cfg.to_dict() and agent.name == method
    agent = load_agent(OLD / "td3bc" / "final.pt")
    assert agent.inference(TensorDict({"observation": torch.zeros(2, 11)}, [2]))["action"].shape == (2, 3)


def test_pre_reshape_run_resumes(tmp_path):
    import json
    import shutil

    from torchrl_defog.datasets import generate_dataset

    generate_dataset("hopper", "medium", steps=300, out=tmp_path / "minari")  # the fixture's data
    run = tmp_path / "run"
    shutil.copytree(OLD / "defog", run)
    old = json.loads((run / "config.json").read_text())
    cfg = RunConfig.from_dict({**old, "dataset_root": str(tmp_path / "minari")})
    out = train_run(cfg, run, resume=True, progress=False)  # finished: resumes at its last step
    final, before = load_checkpoint(out["final"]), load_checkpoint(OLD / "defog" / "final.pt")
    assert final["step"] == before["step"] == 6
    assert all(torch.equal(final["policy_state"][k], v) for k, v in before["policy_state"].items())


def test_defog_eval_default_rates_are_the_runs(tiny_dataset_root, tmp_path):
    from torchrl_defog.cli import main

    out = train_run(get_preset("tiny", method="dt", steps=2, dataset_root=str(tiny_dataset_root), logger="none"),
                    tmp_path / "dt", progress=False)
    rc = main(["eval", str(out["final"]), "--episodes", "1", "--max-steps", "5", "--out", str(tmp_path / "ev"),
               "--no-progress"])
    rows = (tmp_path / "ev" / "dt.csv").read_text().splitlines()
    rates = sorted({float(r.split(",")[rows[0].split(",").index("drop_rate")]) for r in rows[1:]})
    assert rc == 0 and rates == [0.0, 0.8]  # the tiny preset's eval_drop_rates
