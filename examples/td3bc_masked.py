"""TD3+BC on a frame-dropped dataset: DeFog's "TD3+BC masked" baseline (Appendix C.1).

The paper asks whether train-time frame dropping alone (without a Decision Transformer
and its drop-span embedding) makes an offline agent robust: it trains TD3+BC (Fujimoto &
Gu, 2021) on a dataset masked at 50%. Here the same train-time dropping that feeds DeFog
feeds TorchRL's stock ``TD3BCLoss``, through
:func:`torchrl_defog.data.make_transition_buffer`.

What the agent sees. TD3+BC learns from transitions, so the buffer serves single
transitions (one-step windows of the DeFog buffer with ``drop_next=True``, as a ``[B]``
batch):

- ``observation``: the frame the agent has at step t, i.e. the last delivered one
  (stored at ``t - drop_span[t]``);
- ``("next", "observation")``: the frame it has at step t + 1: the true next frame when
  frame t + 1 is delivered, otherwise the same held frame. Both ends of the transition
  are the agent's view, under the same drop mask, which is what a TD target needs: the
  critic bootstraps from what the actor will see at t + 1. (A trajectory's final next
  frame counts as delivered.)
- ``action``, ``("next", "reward")``, ``("next", "done")``: true; the agent still acts
  and collects reward at every step.

The drop mask is re-drawn every ``update_interval`` batches, as for DeFog. Evaluation
(optional) runs the policy in the real environment under random frame dropping with
:class:`~torchrl_defog.FrameDropTransform`, sweeping test drop rates.

Run: ``python examples/td3bc_masked.py --steps 50`` (synthetic Hopper-shaped data,
seconds), or ``python examples/td3bc_masked.py --dataset defog/hopper/medium-v0 --steps
100000 --eval-episodes 10`` (any Minari dataset readable by
:func:`torchrl_defog.data.load_dataset`).

The same networks and loss (:mod:`torchrl_defog.trainers.td3bc`) run inside the
project's pipeline, with checkpoints, ``--resume`` and ``defog eval``: ``defog train
--method td3bc_masked --steps 100000 --out runs/td3bc_masked`` (``--method td3bc`` for
clean data).
"""
from __future__ import annotations

import argparse
import dataclasses
import time
from dataclasses import dataclass, field

import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import SoftUpdate

from torchrl_defog.data import make_transition_buffer
from torchrl_defog.trainers.td3bc import (make_td3bc_actor, make_td3bc_critic,
                                          make_td3bc_loss)


@dataclass
class Args:
    dataset: str = "synthetic"
    """Minari dataset id or path (read with ``torchrl_defog.data.load_dataset``), or
    ``"synthetic"`` for a random Hopper-shaped dataset (smoke tests only: nothing to
    learn)."""
    env: str = "Hopper-v5"
    """Gymnasium env for evaluation (its spaces must match the dataset)."""
    steps: int = 100_000
    """Gradient steps (critic updates)."""
    batch_size: int = 256
    """Transitions per batch."""
    drop_rate: float = 0.5
    """Train-time drop rate of the dataset mask (the paper: 50% for this baseline)."""
    update_interval: int = 500
    """Re-draw the drop mask every this many batches."""
    hidden: int = 256
    """Width of the two hidden layers of actor and critics."""
    actor_lr: float = 3e-4
    """Adam learning rate of the actor."""
    critic_lr: float = 3e-4
    """Adam learning rate of the critics."""
    gamma: float = 0.99
    """Discount factor."""
    tau: float = 0.005
    """Polyak rate of the target networks."""
    policy_noise: float = 0.2
    """Std of the target policy smoothing noise (times the action scale)."""
    noise_clip: float = 0.5
    """Clip of the target policy smoothing noise."""
    policy_freq: int = 2
    """Actor and target updates once every this many critic updates (TD3's delay)."""
    alpha: float = 2.5
    """TD3+BC's weight of the Q term against behaviour cloning."""
    eval_episodes: int = 0
    """Episodes per test drop rate after training (0: no evaluation)."""
    eval_drop_rates: list = field(default_factory=lambda: [0.0, 0.5, 0.8])
    """Test drop rates of the evaluation sweep."""
    eval_max_steps: int = 1000
    """Step limit of an evaluation episode."""
    log_every: int = 1000
    """Print losses every this many steps."""
    seed: int = 0
    """Seeds the buffer (windows, masks), the networks and the evaluation."""
    synthetic_size: int = 5000
    """Transitions of the synthetic dataset."""
    threads: int = 0
    """torch CPU threads (0: torch's default). Small MLPs run fastest on 1."""


def synthetic_dataset(n: int, obs_dim: int = 11, act_dim: int = 3,
                      episode_len: int = 100, seed: int = 0):
    """A random TED dataset of Hopper's shape: random-walk observations, actions in [-1,
    1]."""
    g = torch.Generator().manual_seed(seed)
    steps = torch.randn(n + 1, obs_dim, generator=g) * 0.1
    walk = steps.cumsum(0)
    step = torch.arange(n)
    last = (step % episode_len == episode_len - 1) | (step == n - 1)
    return TensorDict(
        {
            "observation": walk[:-1],
            "action": torch.rand(n, act_dim, generator=g) * 2 - 1,
            "episode": torch.arange(n) // episode_len,
            "next": {
                "observation": walk[1:],
                "reward": torch.rand(n, 1, generator=g),
                "done": last.unsqueeze(-1),
                "terminated": torch.zeros(n, 1, dtype=torch.bool),
                "truncated": last.unsqueeze(-1),
            },
        },
        [n],
    )


def evaluate(actor, args: Args) -> dict:
    """Mean return per test drop rate, the policy acting on the frames it is given."""
    from torchrl.envs import Compose, DoubleToFloat, GymEnv, TransformedEnv

    from torchrl_defog import FrameDropTransform

    results = {}
    for rate in args.eval_drop_rates:
        env = TransformedEnv(GymEnv(args.env), Compose(
            DoubleToFloat(), FrameDropTransform(rate, seed=args.seed)))
        env.set_seed(args.seed)
        returns = []
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            for _ in range(args.eval_episodes):
                # one env: stops at its own done
                td = env.rollout(args.eval_max_steps, actor)
                returns.append(td["next", "reward"].sum().item())
        env.close()
        results[rate] = sum(returns) / len(returns)
        print(f"eval drop rate {rate:.1f}: mean return {results[rate]:.1f} "
              f"over {len(returns)} episodes")
    return results


def main(args: Args) -> dict:
    torch.manual_seed(args.seed)
    if args.threads > 0:
        torch.set_num_threads(args.threads)

    # -- data: frame-dropped transitions, next frame as the agent sees it --------------
    if args.dataset == "synthetic":
        data = synthetic_dataset(args.synthetic_size, seed=args.seed)
    else:
        from torchrl_defog.data import load_dataset

        data = load_dataset(args.dataset)
    rb = make_transition_buffer(
        data,
        batch_size=args.batch_size,
        drop_rate=args.drop_rate,
        update_interval=args.update_interval,
        seed=args.seed,
    )
    obs, act = data["observation"], data["action"]
    # [-1, 1] for MuJoCo data
    low, high = act.min(0).values.floor(), act.max(0).values.ceil()
    # TD3+BC's state normalisation
    obs_mean, obs_std = obs.mean(0), obs.std(0).clamp_min(1e-3)

    # -- networks: deterministic tanh actor, twin critics (TorchRL builds the second)
    # Both standardise the observation with the dataset's statistics inside the module.
    actor = make_td3bc_actor(obs_mean, obs_std, low, high, hidden=args.hidden)
    critic = make_td3bc_critic(obs_mean, obs_std, act.shape[-1], hidden=args.hidden)

    # -- loss (TorchRL's TD3BCLoss, TD(0) target), target networks, optimisers ---------
    loss_fn = make_td3bc_loss(
        actor, critic, alpha=args.alpha, policy_noise=args.policy_noise,
        noise_clip=args.noise_clip,
        gamma=args.gamma,
    )
    target_update = SoftUpdate(loss_fn, tau=args.tau)
    actor_opt = torch.optim.Adam(loss_fn.actor_network_params.values(True, True),
                                 lr=args.actor_lr)
    critic_opt = torch.optim.Adam(loss_fn.qvalue_network_params.values(True, True),
                                  lr=args.critic_lr)

    # -- training loop -----------------------------------------------------------------
    t0 = time.perf_counter()
    log = {}
    for step in range(1, args.steps + 1):
        batch = rb.sample()  # [B] transitions, both ends as the agent sees them
        loss_q, _ = loss_fn.qvalue_loss(batch)
        critic_opt.zero_grad()
        loss_q.backward()
        critic_opt.step()
        log["loss_qvalue"] = loss_q.item()
        if step % args.policy_freq == 0:
            # -lambda Q(s, pi(s)) + BC, after the critic step
            loss_pi, meta = loss_fn.actor_loss(batch)
            actor_opt.zero_grad()
            loss_pi.backward()
            actor_opt.step()
            target_update.step()
            log.update(loss_actor=loss_pi.item(), bc_loss=meta["bc_loss"].item())
        if step % args.log_every == 0 or step == args.steps:
            nan = float("nan")
            actor_loss, bc = log.get("loss_actor", nan), log.get("bc_loss", nan)
            print(
                f"step {step}: critic {log['loss_qvalue']:.4f}  "
                f"actor {actor_loss:.4f}  "
                f"bc {bc:.4f}  masks drawn {rb.sampler.num_draws}  "
                f"({time.perf_counter() - t0:.1f}s)"
            )
    result = {"losses": log, "mask_draws": rb.sampler.num_draws, "actor": actor}
    if args.eval_episodes > 0:
        result["eval"] = evaluate(actor, args)
    return result


def parse_args(argv=None) -> Args:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    for f in dataclasses.fields(Args):
        flag = "--" + f.name.replace("_", "-")
        default = (f.default if f.default is not dataclasses.MISSING
                   else f.default_factory())
        if isinstance(default, list):
            parser.add_argument(flag, type=float, nargs="+", default=default)
        else:
            parser.add_argument(flag, type=type(default), default=default)
    return Args(**vars(parser.parse_args(argv)))


if __name__ == "__main__":
    main(parse_args())
