"""Placement check of :class:`~torchrl_defog.envs.FrameDropTransform` and
:class:`~torchrl_defog.envs.FrameDelayTransform`.

A frame-drop transform holds the entries of its ``in_keys``. A transform that runs *before* it and
derives new entries from those keys (``UnsqueezeTransform(in_keys=["observation"],
out_keys=["observation_cat"])``, ``CatFrames`` to a new key, any transform whose ``out_keys``
differ from its ``in_keys``) builds them from the true frames: a policy reading them never sees a
drop, and nothing fails. :func:`check_placement` refuses that chain with one line naming the
earlier transform and where to put the drop transform instead.

Allowed before it: transforms that rewrite a held key in place (``out_keys == in_keys``:
``DoubleToFloat``, ``ObservationNorm``, in-place ``CatFrames``), derived entries the drop
transform holds too, and plain copies (``RenameTransform(..., create_copy=True)``), which keep the
true value on purpose (e.g. a reconstruction target).
"""
from __future__ import annotations

from typing import Optional

from tensordict import unravel_key
from torchrl.envs import EnvBase, RenameTransform, Transform, TransformedEnv
from torchrl.envs.transforms import Compose

from ._frame_drop_streams import _iter_transforms

__all__ = ["FrameDropPlacementError", "check_placement"]


class FrameDropPlacementError(ValueError):
    """A frame-drop transform placed after a transform that derives new entries from the entries it
    holds (those entries would be built from true frames: the policy would never see a drop)."""


def _deref(ref):
    return ref() if ref is not None else None


def earlier_transforms(transform: Transform) -> tuple:
    """``(transforms that run before transform, base env side first; whether it is attached to an env)``.

    Walks up the containers (the ``Compose`` levels, then the ``TransformedEnv``) and down the
    base envs that are themselves ``TransformedEnv``. Sub-env transforms inside a batched base env
    are not visited.
    """
    before: list = []
    node = transform
    container = _deref(node.__dict__.get("_container"))
    while isinstance(container, Compose):
        siblings = list(container.transforms)
        index = next((i for i, t in enumerate(siblings) if t is node), 0)
        before[:0] = [leaf for t in siblings[:index] for leaf in _iter_transforms(t)]
        node = container
        container = _deref(container.__dict__.get("_container"))
    attached = isinstance(container, EnvBase)
    env = container
    while isinstance(env, TransformedEnv):
        env = env.base_env
        if isinstance(env, TransformedEnv):
            before[:0] = list(_iter_transforms(env.transform))
    return before, attached


def _keys(transform: Transform) -> Optional[tuple]:
    """``(in_keys, out_keys)``, or ``None`` when they are not known yet (some TorchRL transforms,
    e.g. ``TargetReturn`` and ``InitTracker``, read them from their parent env)."""
    try:
        ins, outs = transform.in_keys, transform.out_keys
    except Exception:  # noqa: BLE001 - lazily resolved keys: judged once the chain is attached
        return None
    return [unravel_key(k) for k in ins or ()], [unravel_key(k) for k in outs or ()]


def _derived(ins: list, outs: list, held: list) -> list:
    """``[(in_key, out_key)]``: entries derived from a held key into a key that is not held."""
    pairs = zip(ins, outs) if len(ins) == len(outs) else [(i, o) for i in ins for o in outs]
    return [(i, o) for i, o in pairs if i in held and o != i and o not in held]


def check_placement(transform: Transform) -> bool:
    """Raise :class:`FrameDropPlacementError` if a transform before ``transform`` derives new
    entries from the entries it holds; return whether the chain reaches an env (the check is
    then complete).

    Transforms whose keys are not known yet are skipped; the callers check again when the chain
    is attached and at the first reset.
    """
    before, attached = earlier_transforms(transform)
    held = list(transform.in_keys)
    for earlier in before:
        if isinstance(earlier, RenameTransform) and getattr(earlier, "create_copy", False):
            continue  # a plain copy keeps the true value on purpose
        keys = _keys(earlier)
        if keys is None:
            continue
        derived = _derived(*keys, held)
        if derived:
            raise FrameDropPlacementError(_message(transform, earlier, *keys, derived))
    return attached


def _message(transform: Transform, earlier: Transform, ins: list, outs: list, derived: list) -> str:
    name, other = type(transform).__name__, type(earlier).__name__
    what = ", ".join(f"{o!r} from {i!r}" for i, o in derived)
    return (
        f"{name}(in_keys={list(transform.in_keys)}) is placed after {other}(in_keys={ins} -> "
        f"out_keys={outs}), which derives {what}: those entries are built from true frames, so a "
        f"policy reading them never sees a drop; place {name} before {other} (in a TorchRL "
        f"Decision Transformer pipeline: right after TargetReturn, before UnsqueezeTransform and "
        f"CatFrames)"
    )
