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
    executor : {'single', 'multi'}
        ``SingleThreadedExecutor`` or ``MultiThreadedExecutor`` (2 threads). rclpy 7.1's
        experimental ``EventsExecutor`` is not offered: it holds the interpreter lock while
        spinning and fires no timers with these wheels.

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
            if not rclpy.ok():
                # a signal during construction: declaring a parameter then fails to publish
                # its event on the shut-down context, which is a stop, not a bad config
                print(f'[tse] stopped while starting ({type(exc).__name__})', file=sys.stderr)
                return 0
            print(f'[tse] configuration error: {exc}', file=sys.stderr)
            return 2
        if executor == 'multi':
            ex = MultiThreadedExecutor(num_threads=2)
        else:
            ex = SingleThreadedExecutor()
        ex.add_node(node)
        ex.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception as exc:
        # A signal can shut the context down while the executor is inside a wait: rcl then
        # raises "context is not valid". That is a clean stop, anything else is not.
        if rclpy.ok():
            raise
        print(f'[tse] stopped during shutdown ({type(exc).__name__})', file=sys.stderr)
    finally:
        if node is not None:
            try:
                if hasattr(node, 'on_shutdown'):
                    node.on_shutdown()
            finally:
                node.destroy_node()
        rclpy.try_shutdown()
    return code
