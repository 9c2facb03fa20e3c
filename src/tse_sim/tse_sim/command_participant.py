"""The simulator's command subscriptions in a DDS participant of their own (ROS plumbing).

Every rclpy context is one DDS participant, and a participant receives everything addressed
to it through one reception thread per transport port. The simulator's participant also
receives the acknowledgements for its own publications (16 reliable topics at 10 Hz x the
real-time factor, each matched by several readers), so at 50x the commands queue behind that
traffic. A second context with one node that only subscribes gives the commands a port and
a reception thread to themselves. The node is never spun: the simulator takes its messages
before each plant step (``SimNode._take_commands``).
"""
from __future__ import annotations

import rclpy
from rclpy.context import Context
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

__all__ = ['CommandParticipant']


class CommandParticipant:
    """A node named ``<name>`` in ``namespace`` of its own context (participant), in the
    ROS domain ``domain_id`` (the main node's: ``node.context.get_domain_id()``)."""

    def __init__(self, name: str, namespace: str, domain_id: int) -> None:
        self.context = Context()
        # No ROS arguments: the caller passes fully resolved topic names, so the main
        # node's remappings hold, and a `__node:=` remap does not give two nodes one name.
        rclpy.init(args=[], context=self.context, domain_id=domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = Node(name, namespace=namespace, context=self.context,
                         use_global_arguments=False, enable_rosout=False,
                         start_parameter_services=False)

    def destroy(self) -> None:
        """Destroy the node and shut the context down (idempotent)."""
        if self.node is not None:
            self.node.destroy_node()
            self.node = None
        self.context.try_shutdown()
