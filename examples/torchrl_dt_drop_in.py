"""DeFog inside TorchRL's own Decision Transformer script.

TorchRL's sota ``decision_transformer/dt.py`` (with its ``utils.py``) trains a DT
offline: an env pipeline ``RewardScaling -> TargetReturn -> TensorDictPrimer(action) ->
DoubleToFloat -> ObservationNorm -> UnsqueezeTransform(-> *_cat) -> CatFrames(*_cat)``,
a ``TensorDictModule`` + ``ProbabilisticActor(TanhDelta)`` actor reading ``*_cat`` keys,
``DTLoss`` with ``action_target="action_cat"``, ``DecisionTransformerInferenceWrapper``
for evaluation, a gradient step with clipping, and ``torch.compile`` when asked. This
script keeps that layout, top to bottom, and swaps in DeFog. Every line that differs
from dt.py is marked ``# DEFOG:``:

1. the env: ``FrameDropTransform`` right after ``TargetReturn`` (before
   ``UnsqueezeTransform`` / ``CatFrames``: placed after them it is refused, since the
   stacked windows would hold true frames), and ``drop_span`` stacked with the other
   ``*_cat`` entries;
2. the offline buffer: the dataset with train-time frame dropping
   (``make_defog_buffer``), the same ``RenameTransform`` to ``*_cat`` (it renames
   ``drop_span`` too), reward scaling and observation normalisation as buffer
   transforms;
3. the actor: ``DeFogActor(normalize=False)`` (the pipeline normalises, the model does
   not) behind ``make_defog_policy`` with dt.py's stacked key names and
   ``drop_span_cat``;
4. evaluation: the return per test drop rate, each episode in its own env (a batch
   stopped at the first done would bias returns), with TorchRL's own inference wrapper.

Run it (about a minute on 2 CPU cores at the default tiny size; the dataset is
regenerated from the bundled Hopper policy)::

    python examples/torchrl_dt_drop_in.py --steps 300 --compile
"""
from __future__ import annotations

import argparse
import time
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Tuple

import torch
# dt.py's actor module; DeFog's comes from make_defog_policy
from tensordict.nn import TensorDictModule  # noqa: F401
from torchrl.envs import (
    CatFrames,
    Compose,
    DoubleToFloat,
    GymEnv,
    ObservationNorm,
    RenameTransform,
    RewardScaling,
    TargetReturn,
    TensorDictPrimer,
    TransformedEnv,
    UnsqueezeTransform,
)
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules.tensordict_module import DecisionTransformerInferenceWrapper
from torchrl.objectives import DTLoss

# DEFOG: the dataset with frame dropping
from torchrl_defog.data import load_dataset, make_defog_buffer
from torchrl_defog.envs import FrameDropTransform  # DEFOG
# DEFOG
from torchrl_defog.modules import DeFogActor, check_env_normalisation, make_defog_policy


@dataclass
class Config:
    """dt_config.yaml's fields that matter here (names as there), plus DeFog's."""

    env_name: str = "Hopper-v5"
    # DEFOG: the project's D4RL-like dataset (no hub here)
    dataset: str = "defog/hopper/medium-v0"
    dataset_root: str = "runs/torchrl_dt_drop_in/data"
    dataset_steps: int = 3000
    seed: int = 0
    reward_scaling: float = 0.001
    eval_target_return: float = 3600.0
    stacked_frames: int = 20  # dt.py's context (CatFrames N, inference_context)
    batch_size: int = 32
    lr: float = 1e-3
    weight_decay: float = 5e-4
    warmup_steps: int = 30
    steps: int = 60  # pretrain_gradient_steps
    clip_grad: float = 0.25
    n_embd: int = 64
    n_layer: int = 2
    n_head: int = 1
    dropout: float = 0.1
    compile: bool = False
    device: str = "cpu"
    drop_rate: float = 0.5  # DEFOG: train-time frame dropping (paper: per dataset)
    # DEFOG: re-draw the dataset's drop mask every this many batches
    update_interval: int = 100
    max_drop_span: int = 64  # DEFOG: size of the drop-span embedding table
    eval_drop_rates: Tuple[float, ...] = (0.0, 0.8)  # DEFOG: the test drop rates
    eval_episodes: int = 2
    eval_steps: int = 200
    out: str = "runs/torchrl_dt_drop_in"
    log_interval: int = 20
    extra: dict = field(default_factory=dict)


# ====================================================================
# Environment (dt.py's utils.make_transformed_env)
# ----------------------------------------------------------------------
def make_env(cfg: Config, obs_loc, obs_std, drop_rate: float, seed: int):
    base = GymEnv(cfg.env_name, device="cpu")
    base.set_seed(seed)
    env = TransformedEnv(base)
    env.append_transform(RewardScaling(loc=0, scale=cfg.reward_scaling,
                                       in_keys=["reward"],
                                       standard_normal=False))
    env.append_transform(TargetReturn(cfg.eval_target_return * cfg.reward_scaling,
                                      out_keys=["return_to_go"], mode="reduce"))
    # DEFOG: frames are lost here, after TargetReturn and before anything derives *_cat
    # copies: a dropped step repeats the last delivered observation and return-to-go,
    # drop_span counts the steps since it
    env.append_transform(FrameDropTransform(drop_rate=drop_rate,
                                            in_keys=["observation",
                                                     "return_to_go"], seed=seed))
    env.append_transform(TensorDictPrimer(action=base.action_spec))
    env.append_transform(DoubleToFloat())
    env.append_transform(ObservationNorm(loc=obs_loc, scale=obs_std,
                                         in_keys="observation",
                                         standard_normal=True))
    env.append_transform(UnsqueezeTransform(
        -2,
        # DEFOG: + drop_span, + drop_span_cat
        in_keys=["observation", "action", "return_to_go", "drop_span"],
        out_keys=["observation_cat", "action_cat", "return_to_go_cat", "drop_span_cat"],
    ))
    env.append_transform(CatFrames(
        # DEFOG: + drop_span_cat
        in_keys=["observation_cat", "action_cat", "return_to_go_cat", "drop_span_cat"],
        N=cfg.stacked_frames, dim=-2, padding="constant",
    ))
    return env


# ====================================================================
# Offline replay buffer (dt.py's utils.make_offline_replay_buffer)
# ----------------------------------------------------------------------
def make_offline_replay_buffer(cfg: Config):
    from torchrl_defog.datasets import generate_dataset

    root = Path(cfg.dataset_root)
    # DEFOG: regenerate the dataset from the bundled policy
    if not (root / cfg.dataset).exists():
        generate_dataset("hopper", "medium", steps=cfg.dataset_steps, out=root,
                         seed=cfg.seed)
    # flat TED TensorDict with return_to_go (undiscounted)
    data = load_dataset(cfg.dataset, root=str(root))
    obs_loc = data["observation"].mean(0).float()
    obs_std = data["observation"].std(0).float().clamp_min(1e-6)
    # DEFOG: the buffer drops frames over the whole dataset (first frame of each
    # trajectory kept), reads a dropped step's observation and return-to-go at the last
    # kept one, writes drop_span and ("collector", "mask") before the transforms below
    # run
    buffer = make_defog_buffer(data, context_len=cfg.stacked_frames,
                               batch_size=cfg.batch_size,
                               drop_rate=cfg.drop_rate,
                               update_interval=cfg.update_interval, seed=cfg.seed,
                               device=cfg.device)
    buffer.append_transform(Compose(
        RenameTransform(
            # DEFOG: + drop_span
            in_keys=["action", "observation", "return_to_go", "drop_span"],
            out_keys=["action_cat", "observation_cat", "return_to_go_cat",
                      "drop_span_cat"],
        ),
        RewardScaling(loc=0, scale=cfg.reward_scaling, in_keys=["return_to_go_cat"],
                      standard_normal=False),
        ObservationNorm(loc=obs_loc, scale=obs_std, in_keys=["observation_cat"],
                        standard_normal=True),
    ))
    return buffer, obs_loc, obs_std, data


# ====================================================================
# Model and loss (dt.py's utils.make_dt_model / make_dt_loss)
# ----------------------------------------------------------------------
def make_dt_model(cfg: Config, state_dim: int, action_dim: int):
    transformer = DeFogActor.default_config()
    transformer.n_embd, transformer.n_layer = cfg.n_embd, cfg.n_layer
    transformer.n_head = cfg.n_head
    transformer.n_inner = 4 * cfg.n_embd
    transformer.resid_pdrop = transformer.attn_pdrop = cfg.dropout
    # DEFOG: the drop-span embedding on the state and return-to-go tokens;
    # normalize=False: the env and the buffer normalise (dt.py's pipeline), the model
    # does not normalise again
    net = DeFogActor(state_dim, action_dim, transformer,
                     max_drop_span=cfg.max_drop_span, normalize=False)
    for m in net.modules():  # GPT-2's embedding dropout follows cfg.dropout too
        if isinstance(m, torch.nn.Dropout):
            m.p = cfg.dropout
    return make_defog_policy(
        net,
        observation_key="observation_cat", action_key="action_cat",
        return_to_go_key="return_to_go_cat",
        drop_span_key="drop_span_cat",  # DEFOG
        # torch.compile-able (TorchRL's safe tanh is not)
        distribution_kwargs=dict(safe_tanh=False),
    )


def make_dt_loss(actor):
    loss = DTLoss(actor, loss_function="l2")
    loss.set_keys(action_target="action_cat")
    return loss


# ====================================================================
# Evaluation (dt.py rolls its test env out; here one env per episode and test drop rate)
# ----------------------------------------------------------------------
def evaluate(cfg: Config, inference_policy, obs_loc, obs_std) -> dict:
    out = {}
    for rate in cfg.eval_drop_rates:  # DEFOG: return versus test drop rate
        returns = []
        for ep in range(cfg.eval_episodes):
            env = make_env(cfg, obs_loc, obs_std, drop_rate=rate,
                           seed=cfg.seed + 10_000 + ep)
            if ep == 0 and rate == cfg.eval_drop_rates[0]:
                # DEFOG: warns if both scale the same thing
                check_env_normalisation(env, inference_policy)
            with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
                td = env.rollout(max_steps=cfg.eval_steps, policy=inference_policy,
                                 auto_cast_to_device=True)
            returns.append(float(td["next", "reward"].sum()) / cfg.reward_scaling)
            env.close()
        out[rate] = sum(returns) / len(returns)
    return out


def main(cfg: Config) -> dict:
    device = torch.device(cfg.device)
    offline_buffer, obs_loc, obs_std, data = make_offline_replay_buffer(cfg)
    # model init and dropout, whether the dataset was just made or not
    torch.manual_seed(cfg.seed)
    actor = make_dt_model(cfg, data["observation"].shape[-1], data["action"].shape[-1])
    policy = actor.to(device)
    loss_module = make_dt_loss(actor)
    params = loss_module.actor_network_params.flatten_keys().values()
    optimizer = torch.optim.Adam(params, lr=cfg.lr, weight_decay=cfg.weight_decay,
                                 eps=1.0e-8)
    scheduler = torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda s: min((s + 1) / cfg.warmup_steps, 1))
    inference_policy = DecisionTransformerInferenceWrapper(
        policy=policy, inference_context=cfg.stacked_frames)
    inference_policy.set_tensor_keys(observation="observation_cat", action="action_cat",
                                     return_to_go="return_to_go_cat")
    # (DeFog's actor reads drop_span_cat itself and treats the slots this wrapper masks
    # as span 0;  torchrl_defog.modules.DeFogInferenceWrapper takes the same stacked
    # layout)

    # the loss forward (and through AOTAutograd its backward) is what compiles; the
    # optimiser step stays eager, so the warm-up schedule's new learning rate each step
    # does not recompile it
    loss_fn = torch.compile(loss_module, dynamic=False) if cfg.compile else loss_module

    def update(batch):
        optimizer.zero_grad(set_to_none=True)
        loss_vals = loss_fn(batch)
        loss_vals["loss"].backward()
        # after backward (dt.py clips before: a no-op)
        torch.nn.utils.clip_grad_norm_(policy.parameters(), cfg.clip_grad)
        optimizer.step()
        return loss_vals["loss"].detach()

    t0, losses = time.perf_counter(), []
    for i in range(cfg.steps):
        batch = offline_buffer.sample().to(device)
        losses.append(float(update(batch)))
        scheduler.step()
        if cfg.log_interval and (i % cfg.log_interval == 0 or i == cfg.steps - 1):
            print(f"step {i:5d}  loss {losses[-1]:.4f}  "
                  f"({time.perf_counter() - t0:.1f} s)", flush=True)
    policy.eval()
    returns = evaluate(cfg, inference_policy, obs_loc, obs_std)
    for rate, ret in returns.items():
        print(f"test drop rate {rate:.1f}: mean return {ret:.1f} "
              f"over {cfg.eval_episodes} episodes")
    return {"losses": losses, "returns": returns,
            "train_seconds": time.perf_counter() - t0}


def parse_args(argv=None) -> Config:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    for f in fields(Config):
        if f.name == "extra":
            continue
        default = getattr(Config(), f.name)
        flag = "--" + f.name.replace("_", "-")
        if isinstance(default, bool):
            p.add_argument(flag, action="store_true", default=default)
        elif isinstance(default, tuple):
            p.add_argument(flag, type=lambda s: tuple(float(x) for x in s.split(",")),
                           default=default)
        else:
            p.add_argument(flag, type=type(default), default=default)
    return Config(**vars(p.parse_args(argv)))


if __name__ == "__main__":
    main(parse_args())
