import pytest

from torchrl_defog.configs import PRESETS, RunConfig, get_preset, list_presets, parse_override


def test_paper_table_presets():
    # Appendix B of the paper
    assert (PRESETS["hopper-medium"].drop_rate, PRESETS["hopper-medium"].finetune_drop_rate) == (0.5, 0.8)
    assert PRESETS["halfcheetah-expert"].target_return == 12000.0
    assert PRESETS["walker2d-expert"].drop_rate == 0.9
    p = PRESETS["hopper-medium"]
    assert (p.hidden, p.n_layer, p.n_head, p.batch_size, p.lr, p.steps, p.finetune_steps) == (
        512, 4, 4, 256, 1e-4, 100_000, 20_000)
    for env in ("hopper", "halfcheetah", "walker2d"):
        for level in ("expert", "medium", "medium-replay"):
            assert f"{env}-{level}" in PRESETS and f"{env}-{level}-small" in PRESETS


def test_override_and_roundtrip():
    cfg = get_preset("hopper-medium-small", steps=10, eval_drop_rates=(0.0, 0.5))
    assert cfg.steps == 10
    assert RunConfig.from_dict(cfg.to_dict()) == cfg
    assert parse_override(RunConfig, "steps", "7") == 7
    assert parse_override(RunConfig, "timestep_embedding", "true") is True
    assert parse_override(RunConfig, "eval_drop_rates", "0,0.5,0.9") == (0.0, 0.5, 0.9)


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"drop_rate": 1.5}, "drop_rate"),
        ({"finetune_drop_rate": float("nan")}, "finetune_drop_rate"),
        ({"target_return": -5.0}, "target_return"),
        ({"method": "cql"}, "method"),
        ({"hidden": 30, "n_head": 4}, "divisible"),
        ({"eval_drop_rates": (0.0, 2.0)}, "eval_drop_rates"),
    ],
)
def test_bad_config(kw, match):
    with pytest.raises(ValueError, match=match):
        RunConfig(**kw)


def test_unknown_preset_and_field():
    with pytest.raises(ValueError, match="unknown preset 'hoper'"):
        get_preset("hoper")
    with pytest.raises(ValueError, match="unknown RunConfig field"):
        RunConfig.from_dict({"stpes": 3})
    with pytest.raises(ValueError, match="unknown config field"):
        parse_override(RunConfig, "stpes", "3")
    assert "tiny" in list_presets()


def _train_compute(cfg):
    """Training compute up to a constant: sample-steps x (per-layer width^2 + width^2 of the heads)."""
    steps = cfg.steps + (cfg.finetune_steps if cfg.method == "defog" else 0)
    return steps * cfg.batch_size * cfg.context_len * cfg.hidden ** 2 * (12 * cfg.n_layer + 1)


def test_base_presets_one_configuration_for_the_nine_settings():
    from torchrl_defog.configs import _PAPER_TABLE, PRESETS

    per_setting = ("env", "level", "target_return", "drop_rate", "finetune_drop_rate", "preset")
    shared = None
    for (env, level), (target, rate, ft_rate) in _PAPER_TABLE.items():
        base, small = PRESETS[f"{env}-{level}-base"], PRESETS[f"{env}-{level}-small"]
        assert (base.target_return, base.drop_rate, base.finetune_drop_rate) == (target, rate, ft_rate)
        assert _train_compute(base) >= 3 * _train_compute(small)
        assert base.eval_episodes == 10 and base.head == "deterministic"
        rest = {k: v for k, v in base.to_dict().items() if k not in per_setting}
        assert shared is None or rest == shared, f"{env}-{level}-base differs from the others beyond the paper's table"
        shared = rest
