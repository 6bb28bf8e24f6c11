"""``method="dt"``: a vanilla Decision Transformer (no train-time dropping, no drop-span input),
the paper's main baseline; with an online stage it is ODT."""
from __future__ import annotations

from .base import ONLINE_FIELDS, SEQUENCE_FIELDS, Method, Run

__all__ = ["DTMethod", "HEADS"]

HEADS = ("gaussian", "deterministic")


class DTMethod(Method):
    """The Decision Transformer on clean data: the family's sequence actor without a drop-span
    input, its TorchRL loss (``OnlineDTLoss`` / ``DTLoss`` / cross-entropy), AdamW with warm-up and
    gradient clipping, one-step-per-batch windows from :func:`~torchrl_defog.data.make_defog_buffer`
    at drop rate 0.

    Examples:
        >>> from torchrl_defog.configs import RunConfig
        >>> from torchrl_defog.trainers.algorithms import get_method
        >>> dt = get_method("dt")
        >>> [s.name for s in dt.stages(RunConfig(method="dt"))]
        ['main']
        >>> "drop_rate" in dt.reads, "hidden" in dt.reads
        (False, True)
    """

    name = "dt"
    reads = SEQUENCE_FIELDS | ONLINE_FIELDS
    supports_online = True
    #: the drop-span input key of the policy (None: a vanilla DT input)
    drop_span_key = None

    def validate(self, cfg) -> None:
        if cfg.head not in HEADS:
            raise ValueError(f"head must be one of {HEADS}, got {cfg.head!r}")

    def model_kwargs(self, cfg, family, stats) -> dict:
        return family.model_kwargs(cfg, stats)

    def build_policy(self, cfg, family, stats, model_kwargs: dict):
        return family.sequence_policy(cfg, stats, model_kwargs, drop_span_key=self.drop_span_key)

    def build(self, run: Run) -> None:
        import torch

        from ...data import make_defog_buffer
        from ..trainer import make_optimizer, warmup_schedule

        cfg, dist = run.cfg, run.dist
        run.loss = run.family.sequence_loss(cfg, run.policy, run.stats).to(run.device)
        torch.manual_seed(cfg.seed + 7919 * dist.rank)  # dropout stream of this rank
        run.buffer = make_defog_buffer(
            run.data,
            context_len=cfg.context_len,
            batch_size=cfg.batch_size,
            drop_rate=self.drop_process(cfg),
            update_interval=cfg.update_interval,
            length_weighted=cfg.length_weighted,
            seed=cfg.seed * 1_000_003 + dist.rank,
            device=run.device,
            max_delay=self.max_delay(cfg),
            **self.fill(cfg),
        )

        def new_optimizer(params=None):
            return make_optimizer(run.loss, lr=cfg.lr, weight_decay=cfg.weight_decay, params=params)

        run.new_optimizer = new_optimizer
        run.optimizer = new_optimizer()
        run.scheduler = warmup_schedule(run.optimizer, cfg.warmup_steps)
        run.trainer_kwargs = dict(grad_clip=cfg.grad_clip, check_every=cfg.log_every or None)

    def inference_policy(self, cfg, policy):
        from ...modules import DeFogInferenceWrapper

        return DeFogInferenceWrapper(policy, inference_context=cfg.context_len)

