"""Finding the package's executables the way ``ros2 run`` does, and their signal edges.

ros2run asks the ament index for the package prefix and runs ``<prefix>/lib/<package>/<name>``;
no PATH lookup is involved, so this works for a colcon install and for ``pip install .`` alike.

SIGINT and SIGTERM end every executable with one line on stderr and 128 + the signal number
(the shell's code for it), never a traceback. The handling lives here, importing nothing but
the standard library, so that ``launch`` can install it before a node's module is imported:
that import (scipy) is most of a second of every start-up.
"""

import contextlib
import importlib
import os
import re
import signal
import sys

PACKAGE = "reentry_estimator"
SIGNALS = {signal.SIGINT: "interrupted", signal.SIGTERM: "terminated"}


def find_executable(name):
    """The path of executable ``name`` of this package; LookupError says what is missing."""
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix

    try:
        prefix = get_package_prefix(PACKAGE)
    except (PackageNotFoundError, OSError) as error:
        raise LookupError(
            f"package '{PACKAGE}' is not in the ament index "
            f"(AMENT_PREFIX_PATH={os.environ.get('AMENT_PREFIX_PATH', '')!r}): {error}"
        ) from None
    path = os.path.join(prefix, "lib", PACKAGE, name)
    if not (os.path.isfile(path) and os.access(path, os.X_OK)):
        raise LookupError(f"no executable '{name}' in {os.path.dirname(path)}")
    return path


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM, raised in the main thread as Ctrl-C is; ``signum`` gives the exit code."""

    def __init__(self, signum):
        super().__init__(signum)
        self.signum = signum


_deferring = 0  # > 0: signals are recorded, not raised (a cleanup, starting a child)
_hold_after_first = False
received = []  # signal numbers received so far


def _on_signal(signum, frame):
    global _deferring
    received.append(signum)
    if not _deferring:
        if _hold_after_first:
            _deferring += 1  # for good: the cleanup on the way out is not cut by another
        raise Interrupted(signum)


def _again(signum, frame):
    """SIGALRM after our Interrupted was swallowed: raise it anew, from wherever the code is now."""
    global _deferring
    if not _deferring:
        _deferring += 1
        raise Interrupted(received[0])


def _on_unraisable(unraisable, previous=sys.unraisablehook):
    """Our Interrupted raised where Python ignores exceptions (a gc callback, a ``__del__``) would
    be lost, the command going on: raised again in 10 ms, elsewhere (hold_after_first mode).
    Another exception there once a signal has come is the signal's doing (an object it cut in
    the middle of its construction, finalized on the way out): one line, not a traceback."""
    global _deferring
    if isinstance(unraisable.exc_value, Interrupted) and _hold_after_first and received:
        _deferring = max(0, _deferring - 1)  # the hold taken when it was raised
        signal.signal(signal.SIGALRM, _again)
        signal.setitimer(signal.ITIMER_REAL, 0.01)
        return
    if received and not isinstance(unraisable.exc_value, Interrupted):
        error = unraisable.exc_value
        say(f"ignored after {signal.Signals(received[0]).name}: {type(error).__name__}: {error}")
        return
    previous(unraisable)


def interrupted_by(error):
    """The Interrupted under ``error``, if it was raised while our Interrupted unwound (a lock or
    a library's state the signal left half-changed), else None: such an error is the signal's."""
    seen = set()
    while error is not None and id(error) not in seen:
        seen.add(id(error))
        if isinstance(error, Interrupted):
            return error
        error = error.__context__
    return None


def handle_signals(hold_after_first=False):
    """SIGINT and SIGTERM raise Interrupted from now on (SIGTERM's default kills, no cleanup).

    Installed before ``rclpy.init``: rclpy's own handlers call these after waking its executors.
    ``hold_after_first``: only the first signal raises, later ones are only recorded, for code
    whose cleanup runs as the exception goes up (context managers: a Dask cluster shut down, a
    temporary file removed) before anything can call :func:`hold_signals`.
    """
    global _hold_after_first
    _hold_after_first = _hold_after_first or hold_after_first
    if sys.unraisablehook is not _on_unraisable:
        sys.unraisablehook = _on_unraisable
    for signum in SIGNALS:
        signal.signal(signum, _on_signal)


@contextlib.contextmanager
def deferred_signals():
    """Signals in the block are held, so it is never cut in half (a child started but not
    recorded); the first one is raised at the end."""
    global _deferring
    _deferring += 1
    before = len(received)
    try:
        yield
    finally:
        _deferring -= 1
    if not _deferring and len(received) > before:
        raise Interrupted(received[before])


def hold_signals():
    """Signals are only recorded from now on: for a cleanup, and the exit after it."""
    global _deferring
    _deferring += 1


def interruption(error=None):
    """The signal number an Interrupted (or a bare Ctrl-C's KeyboardInterrupt) stands for."""
    return getattr(error, "signum", None) or (received[0] if received else signal.SIGINT)


def plain(text):
    """``text`` (a docstring's line, for ``--help``) as plain text for a terminal: RST's double
    backticks dropped, the words they marked kept."""
    return re.sub(r"``(.+?)``", r"\1", text)


def say(line):
    """One line on stderr in one write: children share their parent's stderr, and print()
    writes the newline apart, so two lines at once would interleave."""
    sys.stderr.write(line + "\n")
    sys.stderr.flush()


def interrupted(name, signum):
    """``NAME: interrupted`` (or ``terminated``) on stderr; 128 + the signal number."""
    say(f"{name}: {SIGNALS.get(signum, 'interrupted')}")
    return 128 + signum


def launch(name, argv=None):
    """Run executable ``name`` (a module of nodes/) with the signals handled from the first instant.

    For console scripts: ``simulator = reentry_estimator.executables:simulator`` in setup.py.
    """
    handle_signals()
    try:
        module = importlib.import_module(f"{PACKAGE}.nodes.{name}")
    except KeyboardInterrupt as error:
        hold_signals()
        return interrupted(name, interruption(error))
    return module.main(argv)


def simulator():
    return launch("simulator")


def estimator():
    return launch("estimator")


def player():
    return launch("player")


def flight():
    return launch("flight")
