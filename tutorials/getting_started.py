"""
Getting started: DeFog on TorchRL, from a lossy env to a drop curve
===================================================================

DeFog trains a Decision Transformer that keeps acting when observations are lost. This
tutorial builds every piece with TorchRL's own components and the package's:

1. a TorchRL env whose frames are dropped
   (:class:`~torchrl_defog.envs.FrameDropTransform`);
2. an offline dataset the package generates
   (:func:`~torchrl_defog.datasets.generate_dataset`);
3. a replay buffer that drops frames at train time
   (:func:`~torchrl_defog.data.make_defog_buffer`);
4. the drop-span Decision Transformer (:class:`~torchrl_defog.modules.DeFogActor`)
   trained with TorchRL's ``DTLoss`` on TorchRL's ``Trainer``, with the package's hooks;
5. return versus test drop rate (:func:`~torchrl_defog.eval.evaluate_drop_rates`) and
   its plot.

Everything is tiny so that the page builds in well under two CPU minutes: the numbers
show how the pieces fit, not how well DeFog does (the :doc:`results page <../results>`
has that).
"""

# %%
# A TorchRL env that loses frames
# -------------------------------
#
# :class:`~torchrl_defog.envs.FrameDropTransform` goes right after ``TargetReturn``. On
# a dropped step the agent sees the last delivered observation and return-to-go again,
# and ``drop_span`` counts the steps since that frame (0 on a delivered one). Rewards
# stay true.
import textwrap
import warnings

import torch
from torchrl.envs import Compose, DoubleToFloat, GymEnv, StepCounter, TargetReturn
from torchrl.envs import TransformedEnv

from torchrl_defog.envs import FrameDropTransform

torch.manual_seed(0)
torch.set_num_threads(1)  # models this small gain nothing from intra-op threads
env = TransformedEnv(
    GymEnv("Hopper-v5"),
    Compose(
        DoubleToFloat(),
        StepCounter(),
        TargetReturn(3600.0, out_keys=["return_to_go"], mode="reduce"),
        FrameDropTransform(0.5, in_keys=["observation", "return_to_go"], seed=0),
    ),
)
env.set_seed(0)
rollout = env.rollout(10)
print("drop_span:     ", rollout["drop_span"].squeeze(-1).tolist())
# the first entry of the observation the agent sees: held while frames are lost
print("observation[0]:", [round(x, 3) for x in rollout["observation"][:, 0].tolist()])

# %%
# The env's specs are TorchRL's: ``drop_span`` is part of the observation spec, and
# ``check_env_specs`` passes.
from torchrl.envs.utils import check_env_specs

check_env_specs(env)

# %%
# An offline dataset
# ------------------
#
# The package regenerates D4RL-like Hopper, HalfCheetah and Walker2d datasets from
# bundled behaviour policies and writes them as Minari datasets (``defog collect`` on
# the command line). A few thousand steps of Hopper ``medium`` are enough here.
import tempfile

from torchrl_defog.data import DatasetStats, load_dataset
from torchrl_defog.datasets import generate_dataset

path = generate_dataset("hopper", "medium", steps=4000, out=tempfile.mkdtemp())
data = load_dataset(path)
stats = DatasetStats.from_dataset(data)
print(f"{data.shape[0]} steps, {stats.obs_dim} observation dims, "
      f"{stats.act_dim} action dims")

# %%
# Train-time frame dropping
# -------------------------
#
# :func:`~torchrl_defog.data.make_defog_buffer` is a TorchRL replay buffer that samples
# ``[B, K]`` windows. One drop mask covers the whole dataset and is re-drawn every
# ``update_interval`` batches; a dropped step repeats the last kept observation and
# return-to-go, and carries its ``drop_span``, exactly as the env above does.
from torchrl_defog.data import make_defog_buffer

CONTEXT = 10
rb = make_defog_buffer(data, context_len=CONTEXT, batch_size=32, drop_rate=0.5,
                       update_interval=50, seed=0)
batch = rb.sample()
print(batch.batch_size)
keys = sorted(k for k in batch.keys() if isinstance(k, str))
print(textwrap.fill(", ".join(keys), 80))
print("drop spans of one window:", batch["drop_span"][0].squeeze(-1).tolist())

# %%
# The drop-span Decision Transformer and TorchRL's loss
# -----------------------------------------------------
#
# :class:`~torchrl_defog.modules.DeFogActor` is TorchRL's Decision Transformer with a
# drop-span embedding added to the state and return-to-go tokens.
# :func:`~torchrl_defog.modules.make_defog_policy` wraps it in the
# ``ProbabilisticActor`` that TorchRL's ``DTLoss`` takes.
from torchrl.objectives import DTLoss

from torchrl_defog.modules import DeFogActor, make_defog_policy

cfg = DeFogActor.default_config()
cfg.n_embd, cfg.n_layer, cfg.n_head, cfg.n_inner = 32, 1, 1, 128
net = DeFogActor(stats.obs_dim, stats.act_dim, cfg, max_drop_span=32,
                 obs_loc=stats.obs_mean, obs_scale=stats.obs_std, rtg_scale=1000.0)
policy = make_defog_policy(net)
loss = DTLoss(policy)
with torch.no_grad():
    print("loss on one batch:", loss(rb.sample())["loss"].item())

# %%
# Both stages on TorchRL's ``Trainer``
# ------------------------------------
#
# DeFog trains in two stages (the paper's Algorithm 1): a main stage on frames dropped
# at one rate, then a freeze-trunk stage where only the drop-span embedding and the
# action head train, at a higher rate, with the mask re-drawn more often. The package's
# hooks are TorchRL ``TrainerHookBase`` hooks:
# :class:`~torchrl_defog.trainers.FreezeTrunkHook` switches stages at ``at_step``,
# :class:`~torchrl_defog.trainers.DropMaskRefreshHook` re-draws the mask and
# :class:`~torchrl_defog.trainers.LogHook` hands the average losses to a logger (any
# object with TorchRL's ``log_scalar``; here a list).
#
# Offline, TorchRL's ``Trainer`` has nothing to collect: its collector is a stand-in
# that yields one (empty) batch per optimisation step, and the ``process_optim_batch``
# op swaps in a frame-dropped batch from the buffer.
from tensordict import TensorDict
from torchrl.trainers import Trainer

from torchrl_defog.trainers import DropMaskRefreshHook, FreezeTrunkHook, LogHook


class OneBatchPerStep:
    """What TorchRL's Trainer iterates, offline: one placeholder batch per step."""

    init_random_frames = 0

    def __iter__(self):
        while True:
            yield TensorDict({}, [1])

    def shutdown(self):
        pass

    def state_dict(self):
        return {}

    def load_state_dict(self, state):
        pass


class ListLogger:
    """The part of TorchRL's ``Logger`` the hooks use: scalars, here kept in a list."""

    def __init__(self):
        self.scalars = []

    def log_scalar(self, name, value, step=None):
        self.scalars.append((name, float(value), step))


MAIN_STEPS, FINETUNE_STEPS = 400, 100
with warnings.catch_warnings():
    # TorchRL's notice about OptimizerHook
    warnings.simplefilter("ignore", FutureWarning)
    trainer = Trainer(
        collector=OneBatchPerStep(),
        total_frames=MAIN_STEPS + FINETUNE_STEPS,
        frame_skip=1,
        optim_steps_per_batch=1,
        loss_module=loss,
        optimizer=torch.optim.AdamW(loss.parameters(), lr=1e-3, weight_decay=1e-3),
        clip_norm=0.25,
        logger=None,
        progress_bar=False,
    )
trainer.register_op("process_optim_batch", lambda _: rb.sample())
FreezeTrunkHook(policy, rb.sampler, at_step=MAIN_STEPS, drop_rate=0.8,
                update_interval=10,
                make_optimizer=lambda params: torch.optim.AdamW(params, lr=1e-3),
                ).register(trainer)
DropMaskRefreshHook(rb.sampler, every=50).register(trainer)
logger = ListLogger()
LogHook(logger, every=100).register(trainer)
trainer.train()
print(f"stage {trainer.stage!r}, train-time drop rate now {rb.sampler.process.p}")
for name, value, step in logger.scalars:
    print(f"step {step:4d}  {name} {value:.4f}")

# %%
# Return versus test drop rate
# ----------------------------
#
# :class:`~torchrl_defog.modules.DeFogInferenceWrapper` keeps each episode's context
# (held frames, drop spans) and calls the policy on it.
# :func:`~torchrl_defog.eval.evaluate_drop_rates` runs every test rate and episode in
# one batched TorchRL env with a ``FrameDropTransform`` at that rate, reproducibly.
from torchrl_defog.eval import evaluate_drop_rates
from torchrl_defog.modules import DeFogInferenceWrapper

agent = DeFogInferenceWrapper(policy, inference_context=CONTEXT)
sweep = evaluate_drop_rates(agent, "hopper", drop_rates=[0.0, 0.3, 0.6, 0.9],
                            episodes=3, max_steps=150, target_return=3600.0,
                            agent="DeFog", seed=1000, progress=False)
for row in sweep.summary():
    print(f"drop {row['drop_rate']:.1f}: return {row['return_mean']:6.1f} "
          f"± {row['return_sem']:5.1f} ({row['episodes']} episodes)")

# %%
# The drop curve
# --------------
#
# :func:`~torchrl_defog.eval.plot_drop_curves` writes the curve as a PNG (as ``defog
# eval`` does with ``drop_curve.png``); here it is shown on the page.
import matplotlib.pyplot as plt

from torchrl_defog.eval import plot_drop_curves

png = plot_drop_curves(sweep.summary(), f"{tempfile.mkdtemp()}/drop_curve.png",
                       title="DeFog, tiny budget")
fig, ax = plt.subplots(figsize=(6.4, 5.0))
ax.imshow(plt.imread(png))
ax.set_axis_off()
plt.show()

# %%
# Where to go next
# ----------------
#
# - ``defog quickstart`` and ``defog train`` run the same stages at real budgets, with
#   checkpoints, exact resume and logging (:doc:`../guides/cli`).
# - :doc:`../guides/frame_dropping` covers Markov bursts, a random rate per trajectory
#   and transition losses; :doc:`../guides/torchrl_dt` puts DeFog into TorchRL's own DT
#   and ODT scripts.
