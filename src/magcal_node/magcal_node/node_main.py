"""The Jazzy ``main()`` of a single-executor node, shared by the suite's nodes.

``rclpy.init()``; build the node (a configuration error is one fatal log line and exit 1);
``rclpy.spin`` until Ctrl-C or an external shutdown; ``finally`` destroy the node and
``rclpy.try_shutdown()``. (``with rclpy.init()`` is Rolling-only, so it is not used.)
"""

from __future__ import annotations

from typing import Callable, Optional, Sequence

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

from .calibration.errors import MagcalError

#: Errors a node's constructor raises for a bad configuration (parameters, config files).
STARTUP_ERRORS = (ValueError, MagcalError, ParameterException)


def run_node(make_node: Callable[[], Node], name: str,
             args: Optional[Sequence[str]] = None) -> int:
    """Run the node ``make_node()`` builds until shutdown; return a process exit code."""
    rclpy.init(args=args)
    try:
        node = make_node()
    except STARTUP_ERRORS as exc:
        rclpy.logging.get_logger(name).fatal(f'cannot start: {exc}')
        rclpy.try_shutdown()
        return 1
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        # A signal that shuts the context down in the middle of a callback makes its
        # publish or take fail; that is a shutdown, not an error. Anything else is.
        if rclpy.ok():
            raise
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0
