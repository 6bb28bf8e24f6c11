"""Placement checks of the frame-drop transforms: where in a TorchRL env chain a frame-drop process
may go, and how many.

Three rules, checked by :func:`check_placement` when a transform is attached (``TransformedEnv``,
``append_transform``, ``Compose``) and again at its first reset (or spec query) after the chain
changes:

1. **No derived entries before the hold.** A frame-drop transform holds the entries of its
   ``in_keys``. A transform that runs *before* it and derives new entries from those keys
   (``UnsqueezeTransform(in_keys=["observation"], out_keys=["observation_cat"])``, ``CatFrames`` to
   a new key, any transform whose ``out_keys`` differ from its ``in_keys``) builds them from the
   true frames: a policy reading them never sees a drop, and nothing fails. Allowed before it:
   transforms that rewrite a held key in place (``out_keys == in_keys``: ``DoubleToFloat``,
   ``ObservationNorm``, in-place ``CatFrames``), derived entries the drop transform holds too, and
   plain copies (``RenameTransform(..., create_copy=True)``), which keep the true value on purpose
   (e.g. a reconstruction target).
2. **One frame-drop process per env.** Two frame-drop processes in one chain (two
   ``FrameDropTransform``, or a ``FrameDelayTransform`` beside one) share the held entries, the drop
   span and their private state entries: the later one overwrites what the earlier one reports (the
   policy gets held frames with a drop span of 0). There is no stacking: processes are composed in
   one transform (two independent Bernoulli rates ``p`` and ``q`` are one of rate
   ``1 - (1 - p)(1 - q)``; delays with losses are ``FrameDelayTransform(..., drop_rate=p)``; any
   other composition is a :class:`~torchrl_defog.drop.DropProcess` of its own). An env below the
   transform whose specs already carry the transform's drop-span entry (a frame-drop process inside
   the sub-envs of a batched env, or an env that reports spans itself) counts as a second process.
3. **Transforms that need dropped frames come after the process.** A transform class registered
   with role ``"after_drop_process"`` (:func:`register_placement_role`) placed before a frame-drop
   process is refused (and, registered with ``required=True``, also one with no frame-drop process
   before it).

The roles are a registry: a new transform class joins rule 2 with
``register_placement_role(MyTransform, "drop_process")`` or rule 3 with
``register_placement_role(MyTransform, "after_drop_process")``, and calls
``check_placement(self)`` from its ``set_container`` (and its first reset), as
:class:`~torchrl_defog.envs.FrameDelayTransform` does. Sub-env transforms inside a batched base
env are not walked (rule 2 sees them through the specs).
"""
from __future__ import annotations

from typing import Callable, Dict, Optional

from tensordict import unravel_key
from torchrl.envs import EnvBase, RenameTransform, Transform, TransformedEnv
from torchrl.envs.transforms import Compose

from ._frame_drop_streams import _iter_transforms

__all__ = ["FrameDropPlacementError", "check_placement", "register_placement_role", "placement_role",
           "drop_processes"]

ROLES = ("drop_process", "after_drop_process")


class FrameDropPlacementError(ValueError):
    """A frame-drop transform placed where the policy would not see the drops it makes: after a
    transform that derives new entries from the entries it holds, beside a second frame-drop
    process, or after a transform that must come after it."""


class _Role:
    __slots__ = ("role", "describe", "required")

    def __init__(self, role: str, describe: Optional[Callable[[Transform], str]], required: bool):
        self.role, self.describe, self.required = role, describe, required


#: transform class -> its placement role (looked up along the MRO: subclasses share it)
_ROLES: Dict[type, _Role] = {}


def register_placement_role(cls: type, role: str, *, describe: Optional[Callable[[Transform], str]] = None,
                            required: bool = False) -> type:
    """Give the transform class ``cls`` a placement role (see the module's docstring): ``"drop_process"``
    (at most one per env chain) or ``"after_drop_process"`` (never before a frame-drop process; with
    ``required=True``, only after one). ``describe(transform)`` names an instance in the errors
    (default: the class name and ``in_keys``). Returns ``cls``, so it can decorate the class."""
    if role not in ROLES:
        raise ValueError(f"role must be one of {ROLES}, got {role!r}")
    if required and role != "after_drop_process":
        raise ValueError("required=True applies to the 'after_drop_process' role only")
    _ROLES[cls] = _Role(role, describe, bool(required))
    return cls


def _role(transform) -> Optional[_Role]:
    for cls in type(transform).__mro__:
        if cls in _ROLES:
            return _ROLES[cls]
    return None


def placement_role(transform) -> Optional[str]:
    """The placement role of ``transform`` (``"drop_process"``, ``"after_drop_process"`` or ``None``)."""
    role = _role(transform)
    return role.role if role is not None else None


def _describe(transform) -> str:
    role = _role(transform)
    if role is not None and role.describe is not None:
        return role.describe(transform)
    return f"{type(transform).__name__}(in_keys={list(getattr(transform, 'in_keys', None) or [])})"


def _deref(ref):
    return ref() if ref is not None else None


def chain_position(transform: Transform) -> tuple:
    """``(before, after, attached)``: the transforms that run before ``transform`` (base env side
    first), those that run after it within its ``TransformedEnv``, and whether it reaches an env.

    Walks up the containers (the ``Compose`` levels, then the ``TransformedEnv``) and down the
    base envs that are themselves ``TransformedEnv``. Sub-env transforms inside a batched base env
    are not visited, nor the transforms of envs that wrap this one.
    """
    before: list = []
    after: list = []
    node = transform
    container = _deref(node.__dict__.get("_container"))
    while isinstance(container, Compose):
        siblings = list(container.transforms)
        index = next((i for i, t in enumerate(siblings) if t is node), 0)
        before[:0] = [leaf for t in siblings[:index] for leaf in _iter_transforms(t)]
        after.extend(leaf for t in siblings[index + 1:] for leaf in _iter_transforms(t))
        node = container
        container = _deref(container.__dict__.get("_container"))
    attached = isinstance(container, EnvBase)
    env = container
    while isinstance(env, TransformedEnv):
        env = env.base_env
        if isinstance(env, TransformedEnv):
            before[:0] = list(_iter_transforms(env.transform))
    return before, after, attached


def earlier_transforms(transform: Transform) -> tuple:
    """``(transforms that run before transform, whether it is attached to an env)``."""
    before, _, attached = chain_position(transform)
    return before, attached


def drop_processes(env) -> list:
    """The frame-drop processes (transforms with role ``"drop_process"``) of ``env``'s transform
    chain, base env side first (sub-envs of a batched env are not walked)."""
    found = []
    while isinstance(env, TransformedEnv):
        found[:0] = [t for t in _iter_transforms(env.transform) if placement_role(t) == "drop_process"]
        env = env.base_env
    return found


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
    """Raise :class:`FrameDropPlacementError` if ``transform`` breaks one of the module's rules;
    return whether the chain reaches an env (the check is then complete).

    Transforms whose keys are not known yet are skipped; the callers check again when the chain
    is attached and at the first reset.
    """
    before, after, attached = chain_position(transform)
    role = _role(transform)
    if role is not None and role.role == "after_drop_process":
        _check_after_drop(transform, role, before, after, attached)
        return attached
    held = list(transform.in_keys)
    for earlier in before:
        if isinstance(earlier, RenameTransform) and getattr(earlier, "create_copy", False):
            continue  # a plain copy keeps the true value on purpose
        keys = _keys(earlier)
        if keys is None:
            continue
        derived = _derived(*keys, held)
        if derived:
            raise FrameDropPlacementError(_derived_message(transform, earlier, *keys, derived))
    if role is None:
        return attached
    for earlier in before:
        other = _role(earlier)
        if other is not None and other.role == "drop_process":
            raise FrameDropPlacementError(_second_process_message(transform, earlier))
        if other is not None and other.role == "after_drop_process":
            raise FrameDropPlacementError(_after_message(earlier, transform))
    if attached:
        _check_env_below(transform)
    return attached


def _check_after_drop(transform, role: _Role, before: list, after: list, attached: bool) -> None:
    later = next((t for t in after if placement_role(t) == "drop_process"), None)
    if later is not None:
        raise FrameDropPlacementError(_after_message(transform, later))
    if role.required and attached and not any(placement_role(t) == "drop_process" for t in before):
        raise FrameDropPlacementError(
            f"{_describe(transform)} works on dropped frames but no frame-drop process runs before it in "
            f"this env; place it after a FrameDropTransform (or FrameDelayTransform)"
        )


def _check_env_below(transform) -> None:
    """Rule 2 through the specs: the env below already reports the transform's drop span."""
    key = getattr(transform, "drop_span_key", None)
    parent = transform.parent
    if key is None or parent is None:
        return
    try:
        keys = set(parent.full_observation_spec.keys(True, True))
    except Exception:  # noqa: BLE001 - specs not computable yet: judged at the first reset
        return
    if unravel_key(key) in keys:
        raise FrameDropPlacementError(
            f"{_describe(transform)} is placed on an env that already outputs {key!r} (a frame-drop process "
            f"below it, e.g. inside the sub-envs of a batched env): two frame-drop processes in one env share "
            f"the held entries and the drop span; {_compose_hint(transform, None)}"
        )


def _bernoulli_rate(transform) -> Optional[float]:
    from ..drop import BernoulliDrop

    procs = getattr(transform, "processes", None)
    if procs is not None and len(procs) == 1 and type(procs[0]) is BernoulliDrop:
        return float(procs[0].p)
    return None


def _compose_hint(transform, other) -> str:
    p, q = _bernoulli_rate(transform), (None if other is None else _bernoulli_rate(other))
    composed = ""
    if p is not None and q is not None:
        composed = f" (here FrameDropTransform({1.0 - (1.0 - p) * (1.0 - q):.6g}): rates {q:g} and {p:g} together)"
    return (
        "drop frames with one transform and the composed process"
        f"{composed}: two independent Bernoulli rates p and q are one of rate 1 - (1 - p)(1 - q), delays "
        "with losses are FrameDelayTransform(max_delay, drop_rate=p), any other composition is a DropProcess "
        "given as FrameDropTransform(process=...)"
    )


def _second_process_message(transform, earlier) -> str:
    return (
        f"{_describe(transform)} is placed after {_describe(earlier)} in the same env: two frame-drop "
        f"processes share the held entries and the drop span, so the later one overwrites what the earlier "
        f"one reports (the policy gets held frames with drop_span 0); {_compose_hint(transform, earlier)}"
    )


def _after_message(needs_drops, process) -> str:
    name = type(needs_drops).__name__
    return (
        f"{_describe(needs_drops)} is placed before {_describe(process)}: {name} works on the frames the "
        f"drop process delivers, so place it after {type(process).__name__}"
    )


def _derived_message(transform: Transform, earlier: Transform, ins: list, outs: list, derived: list) -> str:
    name, other = type(transform).__name__, type(earlier).__name__
    what = ", ".join(f"{o!r} from {i!r}" for i, o in derived)
    return (
        f"{name}(in_keys={list(transform.in_keys)}) is placed after {other}(in_keys={ins} -> "
        f"out_keys={outs}), which derives {what}: those entries are built from true frames, so a "
        f"policy reading them never sees a drop; place {name} before {other} (in a TorchRL "
        f"Decision Transformer pipeline: right after TargetReturn, before UnsqueezeTransform and "
        f"CatFrames)"
    )
