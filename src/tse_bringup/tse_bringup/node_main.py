"""The ``main()`` every node module uses: loopback middleware, init, spin, clean shutdown."""
from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from typing import Any

from tse_bringup.middleware import MiddlewareConfigError, configure_middleware

__all__ = ['run_node']


def run_node(node_factory: Callable[..., Any], args: Sequence[str] | None = None, *,
             executor: str = 'single') -> int:
    """Run one node until Ctrl-C, SIGTERM or an external shutdown.

    Parameters
    ----------
    node_factory : callable
        Node class (called with no argument after ``rclpy.init``).
    args : sequence of str, optional
        Command line including ``--ros-args`` (default ``sys.argv``).
    executor : {'single', 'multi', 'events'}
        ``SingleThreadedExecutor``, ``MultiThreadedExecutor`` (2 threads) or rclpy's
        experimental ``EventsExecutor`` (faster dispatch for high-rate subscribers).

    Returns
    -------
    int
        Process exit code: 0 on a clean stop, 2 on a configuration error (bad params file,
        missing DDS profile), 1 on an unexpected exception.
    """
    try:
        configure_middleware()
    except MiddlewareConfigError as exc:
        print(f'[tse] {exc}', file=sys.stderr)
        return 2

    import rclpy
    from rclpy.executors import (
        ExternalShutdownException, MultiThreadedExecutor, SingleThreadedExecutor)

    from tse_bringup.base_node import ParamFileError

    try:
        rclpy.init(args=list(args) if args is not None else None)
    except Exception as exc:  # rcl raises RCLError, e.g. for a malformed params file
        print(f'[tse] cannot initialise ROS (malformed --ros-args or params file?): {exc}',
              file=sys.stderr)
        return 2
    node = None
    code = 0
    try:
        try:
            node = node_factory()
        except (ParamFileError, ValueError) as exc:
            print(f'[tse] configuration error: {exc}', file=sys.stderr)
            return 2
        if executor == 'events':
            from rclpy.experimental import EventsExecutor
            ex = EventsExecutor()
        elif executor == 'multi':
            ex = MultiThreadedExecutor(num_threads=2)
        else:
            ex = SingleThreadedExecutor()
        ex.add_node(node)
        ex.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            try:
                if hasattr(node, 'on_shutdown'):
                    node.on_shutdown()
            finally:
                node.destroy_node()
        rclpy.try_shutdown()
    return code
