"""Env steps/s of GymEnv("Hopper-v5") with and without FrameDropTransform, in one run.

Pairs (baseline -> baseline + FrameDropTransform), timed in alternating order over several
repeats, each repeat a ``env.rollout`` of N steps with a constant-action policy (so the env step,
not the policy, is the denominator):

- ``bare``: ``GymEnv`` -> ``TransformedEnv(GymEnv, FrameDropTransform)`` (includes TorchRL's own
  TransformedEnv machinery, which any transform pays);
- ``wrapped``: ``TransformedEnv(GymEnv, Compose())`` -> ``TransformedEnv(GymEnv, FrameDropTransform)``
  (the cost of the transform itself);
- ``pipeline``: ``TransformedEnv(GymEnv, Compose(DoubleToFloat, StepCounter, TargetReturn))`` ->
  the same + ``FrameDropTransform(in_keys=["observation", "return_to_go"])`` (the eval pipeline).

Prints median steps/s (wall clock and process CPU time: on a shared machine the CPU-time ratio is
the steadier one) and the overhead ratio (target: at most 1.10).

    python benchmarks/bench_frame_drop_transform.py [--quick]
"""
from __future__ import annotations

import argparse
import statistics
import time

import torch
from torchrl.envs import Compose, DoubleToFloat, GymEnv, StepCounter, TargetReturn, TransformedEnv

from torchrl_defog import FrameDropTransform


def make(kind: str, with_drop: bool):
    env = GymEnv("Hopper-v5")
    if kind in ("bare", "wrapped") and with_drop:
        return TransformedEnv(env, FrameDropTransform(0.5))
    if kind == "bare":
        return env
    if kind == "wrapped":
        return TransformedEnv(env, Compose())
    transforms = [DoubleToFloat(), StepCounter(), TargetReturn(3600.0, out_keys=["return_to_go"])]
    if with_drop:
        transforms.append(FrameDropTransform(0.5, in_keys=["observation", "return_to_go"]))
    return TransformedEnv(env, Compose(*transforms))


def constant_policy(env):
    action = torch.zeros(env.action_spec.shape, dtype=env.action_spec.dtype)

    def policy(td):
        return td.set("action", action.clone())

    return policy


def time_rollout(env, policy, steps: int) -> tuple:
    """(wall-clock, process CPU-time) steps per second of one rollout."""
    t0, c0 = time.perf_counter(), time.process_time()
    env.rollout(steps, policy, break_when_any_done=False)
    return steps / (time.perf_counter() - t0), steps / (time.process_time() - c0)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="few repeats, short rollouts (smoke test)")
    parser.add_argument("--repeats", type=int, default=None)
    parser.add_argument("--steps", type=int, default=None)
    args = parser.parse_args()
    repeats = args.repeats or (5 if args.quick else 21)
    steps = args.steps or (500 if args.quick else 2000)
    torch.set_num_threads(1)

    print(f"GymEnv('Hopper-v5'), {repeats} repeats x {steps} steps, alternating order, medians")
    for kind in ("bare", "wrapped", "pipeline"):
        envs = {flag: make(kind, flag) for flag in (False, True)}
        policies = {flag: constant_policy(env) for flag, env in envs.items()}
        for flag, env in envs.items():
            env.set_seed(0)
            env.rollout(100, policies[flag], break_when_any_done=False)  # warm-up
        rates = {False: [], True: []}
        for r in range(repeats):
            for flag in ((False, True) if r % 2 == 0 else (True, False)):
                rates[flag].append(time_rollout(envs[flag], policies[flag], steps))
        for i, clock in enumerate(("wall", "cpu")):
            base = statistics.median(x[i] for x in rates[False])
            drop = statistics.median(x[i] for x in rates[True])
            ratio = base / drop  # time per step with / without
            over_us = (1.0 / drop - 1.0 / base) * 1e6
            print(
                f"  {kind:8s} {clock:4s} without: {base:7.0f} steps/s  with FrameDropTransform: {drop:7.0f} steps/s"
                f"  time ratio {ratio:.3f} ({100 * (ratio - 1):+.1f}%, {over_us:+.0f} us/step)"
                f"  {'OK' if ratio <= 1.10 else 'OVER 10%'}"
            )
        for env in envs.values():
            env.close()


if __name__ == "__main__":
    main()
