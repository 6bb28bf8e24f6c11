"""Deployment: a streaming DeFog controller without env or TorchRL in its interface, an exported
policy file that torch alone loads, and frame-delay arithmetic (ages instead of drop coins)."""
from .._lazy import lazy_exports

_EXPORTS = {
    "DeFogController": ".controller", "DeFogStep": ".controller", "PredictedFill": ".fill",
    "export_policy": ".export", "load_exported": ".export",
    "arrival_spans": ".delay",
    "push_context": ".context", "record_action": ".context",
}
__all__ = list(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
