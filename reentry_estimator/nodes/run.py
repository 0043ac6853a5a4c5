"""The life of a node executable: init, build (refusing bad parameters), spin, shut down.

Also the edges every node executable shares: ``--help`` without starting ROS, a params file
that cannot be read refused in one line, and SIGINT / SIGTERM at any moment (from the start
with ``executables.launch``) ending in one line and 128 + the signal number, no traceback;
and how the nodes make their publishers (``create_output``) and drain their inputs (``drain``).
"""

import contextlib
import itertools
import sys

import rclpy
import yaml
from rclpy.duration import Duration
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.exceptions import InvalidHandle
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor

from ..core.errors import FAILURES
from ..executables import (
    deferred_signals,
    handle_signals,
    hold_signals,
    interrupted,
    interruption,
    plain,
    received,
    say,
)
from ..share import config_dir

ACK_TIMEOUT = 5.0  # s to wait, per publisher, for the subscribers to acknowledge the last messages


def split_ros_args(argv):
    """(the program's own arguments, argv[0] first; the ROS arguments) as rcl splits them:
    from each ``--ros-args`` up to ``--`` or the end.

    rclpy.init gets only argv[0] and the ROS part: rcl reads ``FROM:=TO`` outside ``--ros-args``
    as its deprecated remap syntax, and would take the player's ``--remap FROM:=TO`` for one.
    """
    own, ros, inside = list(argv[:1]), [], False
    for arg in argv[1:]:
        if arg == "--ros-args":
            inside = True
            ros.append(arg)
        elif inside and arg == "--":
            inside = False
        elif inside:
            ros.append(arg)
        else:
            own.append(arg)
    return own, ros


def params_file_error(ros_args):
    """Why a ``--params-file`` given cannot be read (None if all can): checked before rcl, which
    would fail with a traceback naming its own sources."""
    if ros_args[-1:] == ["--params-file"]:
        return "--params-file needs a file"
    for flag, path in itertools.pairwise(ros_args):
        if flag != "--params-file":
            continue
        try:
            with open(path, encoding="utf-8") as handle:
                yaml.safe_load(handle)
        except OSError as error:
            return f"params file {path}: {error.strerror}"
        except (yaml.YAMLError, UnicodeDecodeError) as error:
            return f"params file {path}: not valid YAML: {' '.join(str(error).split())}"
    return None


def usage(name, doc, files):
    """The ``--help`` text of a node executable configured by ROS parameters only (``doc``: its
    module docstring, whose first line says what it does after the command)."""
    description = plain((doc or "").strip().splitlines()[0].split("``: ", 1)[-1]) if doc else ""
    lines = [
        f"usage: {name} [-h] [--ros-args [--params-file FILE] [-p NAME:=VALUE] [-r FROM:=TO] ...]",
        "",
        f"The ROS 2 node '{name}': {description}",
        "",
        "Its parameters and their defaults are in:",
    ]
    lines += [f"  {config_dir() / f}" for f in files]
    lines += [
        "",
        "Change them with ROS arguments, files first, later ones winning:",
        f"  ros2 run reentry_estimator {name} --ros-args --params-file F -p name:=value",
        "",
        "options:",
        "  -h, --help  show this help and exit (ROS is not started)",
    ]
    return "\n".join(lines)


def run_node(name, node_class, args=None, node_kwargs=None, files=(), doc=None):
    """Exit code 2 (and the reason on stderr) if the node cannot start, 1 if it failed, else 0;
    128 + the signal on SIGINT / SIGTERM; 0 after ``--help`` (``files``: its params files).

    A node with a ``done`` future spins until it completes (the simulator and the player end by
    themselves); the others spin until Ctrl-C or shutdown.
    """
    handle_signals()
    built, signum = [], None
    try:
        code = _life(name, node_class, list(sys.argv if args is None else args), node_kwargs or {}, files, doc, built)
    except KeyboardInterrupt as error:
        signum = interruption(error)
    except ExternalShutdownException:
        code = 0
    except Exception:
        if not received:  # a real failure: its traceback is wanted
            raise
        signum = received[0]  # rclpy shut the context down under a call, on the signal
    finally:
        hold_signals()  # for good: nothing may cut the cleanup, nor the exit after it
        release(built)
    if signum or received:  # also one that came during the cleanup
        return interrupted(name, signum or received[0])
    return code


def create_output(node, kind, topic, qos):
    """``node``'s publisher of ``kind`` on ``topic``, without rclpy's default event handlers
    (incompatible QoS, incompatible type), which only log: the subscriber's own handlers log
    the same mismatch. Each is a waitable that a SingleThreadedExecutor adds to the wait set it
    rebuilds in Python for every batch of callbacks, so two per publisher cost a graph of
    unpaced nodes more per sample than a callback does."""
    return node.create_publisher(kind, topic, qos, event_callbacks=PublisherEventCallbacks(use_default_callbacks=False))


def drain(subscription):
    """The messages waiting in ``subscription``'s queue, taken now, in order, with their
    message info (a dict: ``received_timestamp``, ...).

    rclpy's executors take one message per subscription per wait, and a SingleThreadedExecutor
    rebuilds its wait set in Python for every wait: a subscriber that takes only what its
    callback is given falls behind a burst (a replay, a publisher in a faster process) by all
    but one message a wait, until its queue's depth drops the oldest. Taking the rest in the
    callback keeps up. The take is the one the executors make (``handle.take_message``).
    """
    while True:
        try:
            with subscription.handle:
                taken = subscription.handle.take_message(subscription.msg_type, subscription.raw)
        except InvalidHandle:  # destroyed meanwhile (the node shutting down): nothing waits
            return
        if taken is None:
            return
        yield taken


def new_executor(graph):
    """A SingleThreadedExecutor, recorded in ``graph``; a signal waits until it is built, since
    one cut short in its ``__init__`` prints a traceback from its ``__del__``."""
    with deferred_signals():
        executor = SingleThreadedExecutor()
        graph.append(executor)
    return executor


def release(graph):
    """Shut down what ``graph`` holds, newest first (executors, nodes), then rclpy; never raises."""
    for item in reversed(graph):
        with contextlib.suppress(Exception):
            if isinstance(item, Executor):
                item.shutdown()
            else:
                item.destroy_node()
    with contextlib.suppress(Exception):
        rclpy.try_shutdown()


def _life(name, node_class, argv, node_kwargs, files, doc, built):
    own, ros = split_ros_args(argv)
    if "-h" in own[1:] or "--help" in own[1:]:
        print(usage(name, doc, files))
        return 0
    error = params_file_error(ros)
    if error:
        say(f"{name}: error: {error}")
        return 2
    try:
        rclpy.init(args=own[:1] + ros)
    except RuntimeError as error:  # rclpy's RCLError: arguments rcl refuses
        if received:
            raise
        say(f"{name}: error: {str(error).splitlines()[0] if str(error) else repr(error)}")
        return 2
    # Built in two steps so that a node interrupted half-way is still destroyed.
    node = node_class.__new__(node_class)
    built.append(node)
    try:
        node.__init__(**node_kwargs)
    except FAILURES as error:
        say(f"{name}: error: {error}")
        return 2
    executor = new_executor(built)
    executor.add_node(node)
    done = getattr(node, "done", None)
    if done is None:
        executor.spin()
    else:
        executor.spin_until_future_complete(done)
        # A writer that exits takes its unacknowledged messages with it: a subscriber still
        # behind (a loaded machine, an unpaced run) would lose the end of the data.
        for publisher in node.publishers:
            publisher.wait_for_all_acked(Duration(seconds=ACK_TIMEOUT))
    return 1 if getattr(node, "failed", None) else 0
