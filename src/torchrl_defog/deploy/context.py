"""The K-step context of a DeFog policy: :mod:`torchrl_defog.modules.context`, re-exported here.

The context-keeping logic shared by :class:`~torchrl_defog.deploy.DeFogController` and
:class:`~torchrl_defog.modules.DeFogInferenceWrapper` lives in the modules layer (plain torch);
``from torchrl_defog.deploy.context import push_context, record_action`` keeps working.
"""
from ..modules.context import push_context, record_action

__all__ = ["push_context", "record_action"]
