"""The life of a node executable: init, build (refusing bad parameters), spin, shut down."""

import sys

import rclpy
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException

from ..bag.reader import BagError
from ..core.params import ParameterError

ACK_TIMEOUT = 5.0   # s to wait, per publisher, for the subscribers to acknowledge the last messages


def run_node(name, make_node, args=None):
    """Exit code 2 (and the reason on stderr) if the node cannot start, 1 if it failed, else 0.

    A node with a ``done`` future spins until it completes (the simulator and the player end by
    themselves); the others spin until Ctrl-C or shutdown.
    """
    rclpy.init(args=args)
    try:
        node = make_node()
    except (ParameterError, ValueError, BagError) as error:
        print(f"{name}: error: {error}", file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    try:
        done = getattr(node, "done", None)
        if done is None:
            rclpy.spin(node)
        else:
            rclpy.spin_until_future_complete(node, done)
            # A writer that exits takes its unacknowledged messages with it: a subscriber still
            # behind (a loaded machine, an unpaced run) would lose the end of the data.
            for publisher in node.publishers:
                publisher.wait_for_all_acked(Duration(seconds=ACK_TIMEOUT))
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 1 if getattr(node, "failed", None) else 0
