"""``method="td3bc"`` / ``"td3bc_masked"``: the paper's TD3+BC baselines, on clean data and on
frame-dropped data (Appendix C.1); the pieces are in :mod:`torchrl_defog.trainers.td3bc`."""
from __future__ import annotations

from .base import DROP_FIELDS, TD3BC_FIELDS, Method, ReadsDropSchedule, Run

__all__ = ["TD3BCMethod", "TD3BCMaskedMethod"]


class TD3BCMethod(Method):
    """TD3+BC on clean data: TorchRL's ``TD3BCLoss`` (twin critics, ``SoftUpdate`` targets), the
    critic step as the trainer's optimiser step and the delayed actor step as a hook, one Adam
    with an actor and a critic group, ``[B]`` transitions from
    :func:`~torchrl_defog.data.make_transition_buffer`. Needs continuous actions; no online stage,
    one process; ``precision="auto"`` means fp32 (small MLPs, a precision-sensitive TD target);
    ``compile`` is refused (TorchRL's functional calls bypass ``nn.Module.compile``).

    Examples:
        >>> from torchrl_defog.configs import get_preset
        >>> from torchrl_defog.trainers.algorithms import get_method
        >>> get_method("td3bc").check_fields(get_preset("tiny", method="td3bc", batch_size=64))
        Traceback (most recent call last):
        ...
        ValueError: method 'td3bc' does not read batch_size (set to 64, preset/default 8): leave
        it at 8 or choose a method that reads it
    """

    name = "td3bc"
    reads = TD3BC_FIELDS
    supports_online = False
    supports_ddp = False
    keeps_context = False
    auto_precision = "fp32"

    def validate(self, cfg) -> None:
        from ..._registry import family_for
        from ..._validation import check_rate

        for name in ("td3bc_policy_freq", "td3bc_hidden", "td3bc_batch_size"):
            if int(getattr(cfg, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(cfg, name)!r}")
        for name in ("td3bc_tau", "td3bc_gamma"):
            check_rate(getattr(cfg, name), name)
        for name in ("td3bc_alpha", "td3bc_policy_noise", "td3bc_noise_clip", "td3bc_lr"):
            if not getattr(cfg, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(cfg, name)!r}")
        if cfg.compile:
            raise ValueError(
                f"compile does not apply to method {self.name!r}: TorchRL's TD3BCLoss calls its MLPs through "
                "functional parameter swaps, which nn.Module.compile does not reach (a compile=True run compiled "
                "no graph); train it without compile"
            )
        family = family_for(cfg.env)
        if not family.continuous_actions:
            raise ValueError(f"method {self.name!r} needs continuous actions; {family.name} env {cfg.env!r} has "
                             "discrete ones")

    def model_kwargs(self, cfg, family, stats) -> dict:
        return dict(obs_dim=int(stats.obs_dim), act_dim=int(stats.act_dim), hidden=int(cfg.td3bc_hidden))

    def build_policy(self, cfg, family, stats, model_kwargs: dict):
        from .. import td3bc as pieces

        actor = pieces.build_td3bc_actor(cfg, stats, model_kwargs)
        return actor.module, actor

    def build(self, run: Run) -> None:
        from torchrl.objectives import SoftUpdate

        from ...data import make_transition_buffer
        from .. import td3bc as pieces

        cfg, stats = run.cfg, run.stats
        pieces.check_transition_data(cfg.method, run.data)
        actor = run.policy
        critic = pieces.make_td3bc_critic(stats.obs_mean, stats.obs_std, stats.act_dim,
                                          hidden=run.model_kwargs["hidden"])
        td3bc = pieces.make_td3bc_loss(
            actor, critic, alpha=cfg.td3bc_alpha, policy_noise=cfg.td3bc_policy_noise,
            noise_clip=cfg.td3bc_noise_clip, gamma=cfg.td3bc_gamma,
        )
        td3bc.to(run.device)
        target_updater = SoftUpdate(td3bc, tau=cfg.td3bc_tau)
        run.buffer = make_transition_buffer(
            run.data,
            batch_size=cfg.td3bc_batch_size,
            drop_rate=self.drop_process(cfg),
            update_interval=cfg.update_interval,
            length_weighted=cfg.length_weighted,
            seed=cfg.seed * 1_000_003,
            device=run.device,
            max_delay=self.max_delay(cfg),
            **self.fill(cfg),
        )
        run.loss = pieces.TD3BCCriticLoss(td3bc)
        run.optimizer = pieces._optimizer(td3bc, cfg.td3bc_lr)
        run.trainer_kwargs = dict(grad_clip=None)
        run.batch_ops.append(pieces.to_transitions)
        run.hooks.append(pieces.TD3BCActorHook(td3bc, target_updater, cfg.td3bc_policy_freq))


class TD3BCMaskedMethod(ReadsDropSchedule, TD3BCMethod):
    """TD3+BC on frame-dropped data: the agent learns on the observations it holds, under the
    main stage's drop process (Bernoulli at ``drop_rate``, linear from ``drop_rate_start``,
    ``markov_drop``, ``max_delay``), mask re-drawn every ``update_interval`` batches."""

    name = "td3bc_masked"
    reads = TD3BC_FIELDS | DROP_FIELDS
