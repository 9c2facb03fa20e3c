"""A :class:`~tse_bringup.base_node.TseNode` that builds itself in ``_setup()``.

The device nodes (the bridges, the virtual devices) declare their parameters in the base
constructor, then open devices, publishers and timers from them in :meth:`SetupNode._setup`.
When that raises (a bad parameter, a port in use), the half-built node is destroyed before
the error propagates, so no publisher or guard condition is left behind in the context.
"""
from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from tse_bringup.base_node import ParamSpec, TseNode

__all__ = ['SetupNode']


class SetupNode(TseNode):
    """Declares ``param_specs``, then calls :meth:`_setup`; destroys the node if it raises.

    Parameters
    ----------
    node_name : str
        ROS node name.
    param_specs : sequence of ParamSpec
        The node's parameters.
    **kwargs
        Passed to :class:`~tse_bringup.base_node.TseNode` (and rclpy's ``Node``).
    """

    def __init__(self, node_name: str, *, param_specs: Sequence[ParamSpec] = (),
                 **kwargs: Any) -> None:
        super().__init__(node_name, param_specs=param_specs, **kwargs)
        try:
            self._setup()
        except Exception:
            self._destroy_unfinished()
            raise

    def _setup(self) -> None:
        """Open the node's devices, publishers and timers from ``self.params``."""
        raise NotImplementedError

    def _destroy_unfinished(self) -> None:
        """Destroy the node after :meth:`_setup` raised.

        Only what :class:`TseNode` owns by default: a subclass's own ``destroy_node`` may
        expect a finished setup.  A subclass whose ``destroy_node`` copes with a partial one
        overrides this to call it.
        """
        TseNode.destroy_node(self)
