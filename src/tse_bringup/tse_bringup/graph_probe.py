"""A private rclpy context that looks at a running graph: nodes, topics, first messages."""
from __future__ import annotations

import importlib
import time
from typing import Any

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile

from tse_bringup.middleware import configure_middleware

__all__ = ['GraphProbe', 'message_class']


def message_class(type_name: str) -> Any:
    """Import the Python class of ``'pkg/msg/Type'``."""
    pkg, kind, name = type_name.split('/')
    return getattr(importlib.import_module(f'{pkg}.{kind}'), name)


class GraphProbe:
    """Discovery and first-message checks from its own context (safe beside other nodes)."""

    def __init__(self, domain_id: int, node_name: str = 'tse_graph_probe') -> None:
        configure_middleware()
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = Node(node_name, context=self.context, start_parameter_services=False,
                         enable_rosout=False)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._watched: set[str] = set()
        self._subs: dict[str, Any] = {}
        self._seen: set[str] = set()

    def node_names(self) -> set[tuple[str, str]]:
        """(name, namespace) of every node visible."""
        return set(self.node.get_node_names_and_namespaces())

    def watch_topics(self, topics: set[str]) -> None:
        """Subscribe (raw) to each topic as soon as its type is known."""
        self._watched |= set(topics)

    def _subscribe_known(self) -> None:
        pending = self._watched - set(self._subs)
        if not pending:
            return
        for name, types in self.node.get_topic_names_and_types():
            if name in pending and types:
                self._subs[name] = self.node.create_subscription(
                    message_class(types[0]), name,
                    lambda _msg, topic=name: self._seen.add(topic), QoSProfile(depth=10),
                    raw=True)

    def topics_with_data(self) -> set[str]:
        """Watched topics that delivered at least one message."""
        self._subscribe_known()
        return set(self._seen)

    def subscribes(self, node_name: str, namespace: str, topic: str) -> bool:
        """Whether the node has a subscription on ``topic`` that discovery has seen."""
        return any(i.node_name == node_name and i.node_namespace == namespace
                   for i in self.node.get_subscriptions_info_by_topic(topic))

    def spin(self, duration_s: float) -> None:
        """Process callbacks for about ``duration_s``."""
        end = time.monotonic() + duration_s
        while True:
            left = end - time.monotonic()
            if left <= 0:
                break
            self.executor.spin_once(timeout_sec=min(left, 0.05))

    def close(self) -> None:
        """Destroy the node and shut the private context down."""
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
