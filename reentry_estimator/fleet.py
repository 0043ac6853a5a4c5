"""Many bags or flights at once, as Dask tasks: ``batch`` and ``montecarlo`` on a cluster.

A task is a plain top-level function of picklable arguments (a bag's path, the config
dataclasses, seeds), so any Dask worker that has this package installed can run it; bags
are passed as absolute paths, so workers on other hosts need them at the same path. The
client keeps a bounded window of tasks in flight and hands results back in the order the
work was given, so a run is the serial run, row for row, and memory stays flat however
many bags there are. Dask is imported only here and only when a cluster is asked for:
the nodes and the core never need it.
"""

import logging
import os
import sys
import time
from contextlib import ExitStack, contextmanager
from pathlib import Path

from .core import filter_error as fe
from .core import montecarlo
from .core import output_error as oe
from .core.errors import FAILURES
from .core.flight_models import PARAMETERS
from .estimates_bag import EstimatesBag
from .executables import deferred_signals
from .offline import CONVERGENCE_COLUMNS, HEALTH_COLUMNS, estimate_bag, parameter_cells, parameter_columns, run_cells
from .staging import staged

CONNECT_TIMEOUT = 10.0  # s to reach a running scheduler: an unreachable one is an error, not a hang
WORKER_TIMEOUT = 30.0  # s for a running scheduler to have at least one worker
WINDOW_PER_THREAD = 4  # tasks in flight (or done, waiting for an earlier one) per worker thread
CHUNKS_PER_THREAD = 8  # Monte Carlo tasks per worker thread: few enough that a task outweighs its overhead
PROGRESS_PERIOD = 10.0  # s between progress lines when stderr is not a terminal

BAG_COLUMNS = (
    "bag",
    "status",
    "reason",
    "model",
    "runs",
    "samples",
    "estimates",
    "tf_s",
    "k",
    "cl",
    "cm_alpha",
    "cl_sigma",
    "cm_alpha_sigma",
    "nonfinite",
    "old",
    "duplicate",
    "stamp",
    "incomplete",
    "resets",
)
# Then every parameter a filter may estimate (offline.parameter_columns), empty where a bag's does
# not: one header for bags estimated with different parameters, and for every summary.csv; then the
# last run's convergence and health (tf_s only when its flag held to the end: offline.Run.held_tf).
BATCH_COLUMNS = (
    BAG_COLUMNS
    + tuple(c for c in parameter_columns(PARAMETERS) if c not in BAG_COLUMNS)
    + CONVERGENCE_COLUMNS
    + HEALTH_COLUMNS
)


class FleetError(Exception):
    """The cluster could not be reached or used, or a Monte Carlo task failed."""


# Errors whose message says it all: every refusal of data (a ValueError, a bag's and a parameter's
# too), a truth's divergence, a file, the cluster; any other (a bare division by zero) is shown with
# its type.
PLAIN_ERRORS = (ValueError, FloatingPointError, OSError, FleetError)


def described(error):
    """An exception's message, after its type unless it is one of PLAIN_ERRORS: as the CLI prints it."""
    text = str(error).strip() or "(no message)"
    return text if isinstance(error, PLAIN_ERRORS) else f"{type(error).__name__}: {text}"


def one_line(error):
    """:func:`described` on one line, for a summary cell or a report line."""
    return " ".join(described(error).split())


def default_workers():
    """One worker process per core this process may run on."""
    return len(os.sched_getaffinity(0))


def check_cluster(scheduler=None, workers=None):
    """A ValueError for --scheduler / --workers that :func:`client` cannot use: for the commands to
    call before they create anything."""
    if workers is not None and workers < 0:
        raise ValueError(f"--workers {workers}: give 0 (serial) or more")
    if scheduler is not None and workers is not None:
        raise ValueError("--workers is for the embedded cluster: a running scheduler has its own workers")


@contextmanager
def client(scheduler=None, workers=None):
    """A Dask client: of the running scheduler at ``scheduler``, else of an embedded LocalCluster
    of ``workers`` single-threaded processes (default one per core); None for ``workers == 0``,
    the serial path, in this process.

    Single-threaded workers because the filter is Python around small compiled kernels that hold
    the interpreter lock: threads would only share it.
    """
    check_cluster(scheduler, workers)
    if scheduler is None and workers == 0:
        yield None
        return
    from distributed import Client, LocalCluster

    if scheduler is not None:
        try:
            dask_client = Client(scheduler, timeout=CONNECT_TIMEOUT)
        except Exception as error:  # refused, timed out, a malformed address, not a Dask scheduler
            raise FleetError(f"cannot reach the Dask scheduler at {scheduler}: {one_line(error)}") from None
        with dask_client:
            try:
                dask_client.wait_for_workers(1, timeout=WORKER_TIMEOUT)
            except TimeoutError:
                raise FleetError(
                    f"the Dask scheduler at {scheduler} has no worker (none joined within {WORKER_TIMEOUT:g} s)"
                ) from None
            yield dask_client
        return
    import dask

    cluster, failed = None, None
    with ExitStack() as stack:
        # The start is not cut by a signal (executables.deferred_signals, as the node executables
        # build their executors; cut, it left the nanny's tasks to print tracebacks): one that
        # comes meanwhile is raised once the cluster is whole and in the stack, which shuts it down.
        with deferred_signals():
            try:
                # Without the workers' statistical profiler: it samples every thread's stack every 10 ms,
                # time taken from the filter's Python, which holds the interpreter lock.
                with dask.config.set({"distributed.worker.profile.enabled": False}):
                    cluster = LocalCluster(
                        n_workers=workers or default_workers(),
                        threads_per_worker=1,
                        processes=True,
                        dashboard_address="127.0.0.1:0",
                        silence_logs=logging.ERROR,
                    )
                stack.enter_context(cluster)
            except Exception as error:  # raised below, unless a signal (raised first) is the cause
                failed = error
        if failed is not None:
            raise FleetError(f"cannot start a local Dask cluster: {one_line(failed)}")
        yield stack.enter_context(Client(cluster))


def where(dask_client):
    """Where the work ran, for the closing line."""
    if dask_client is None:
        return "serial, in this process"
    n = len(dask_client.nthreads())
    return f"{n} Dask worker{'s' if n != 1 else ''} at {dask_client.scheduler.address}"


def ordered_map(dask_client, fn, items, done=None):
    """``fn(*item)`` for each item: yields (result, None), or (None, reason) for a task that failed
    (a worker lost, the function raised), in the order of ``items``.

    On Dask, at most WINDOW_PER_THREAD tasks a worker thread are in flight or done and waiting for
    an earlier one to finish, so neither the scheduler nor this process holds more than that.
    Without a client (the serial path) each runs here in turn and an exception propagates.
    ``done(index)`` is called as each item finishes, in whatever order they do.
    """
    if dask_client is None:
        for i, item in enumerate(items):
            result = fn(*item)
            if done is not None:
                done(i)
            yield result, None
        return
    from distributed import as_completed

    window = WINDOW_PER_THREAD * max(1, sum(dask_client.nthreads().values()))
    pending = iter(enumerate(items))
    index = {}  # future key -> item index
    finished = {}  # item index -> (result, reason), until its turn
    next_out = submitted = 0
    running = as_completed()

    def submit():
        nonlocal submitted
        while submitted - next_out < window:
            item = next(pending, None)
            if item is None:
                return
            future = dask_client.submit(fn, *item[1], pure=False)
            index[future.key] = item[0]
            running.add(future)
            submitted += 1

    submit()
    for future in running:
        i = index.pop(future.key)
        try:
            finished[i] = (future.result(), None)
        except Exception as error:  # the worker boundary: a task lost or raising anything is its failed item
            finished[i] = (None, one_line(error))
        future.release()
        if done is not None:
            done(i)
        while next_out in finished:
            yield finished.pop(next_out)
            next_out += 1
        submit()


class Progress:
    """Progress on stderr: a bar redrawn in place on a terminal, else a plain line every
    PROGRESS_PERIOD s (a log stays readable), and a last line with the time taken either way."""

    def __init__(self, total, label, stream=None):
        self.total, self.label = total, label
        self.stream = sys.stderr if stream is None else stream
        self.tty = self.stream.isatty()
        self.count = 0
        self.start = self.shown = time.monotonic()

    def _line(self):
        bar = "=" * round(24 * self.count / self.total) if self.total else ""
        return f"  {self.label} {self.count}/{self.total} [{bar:<24}] {time.monotonic() - self.start:.1f} s"

    def add(self, n=1):
        self.count += n
        if self.tty:
            print("\r" + self._line(), end="", file=self.stream, flush=True)
        elif time.monotonic() - self.shown >= PROGRESS_PERIOD:
            self.shown = time.monotonic()
            print(self._line(), file=self.stream, flush=True)

    def note(self, text):
        """A line of its own (a failed bag), above the bar."""
        print(("\r\033[K" if self.tty else "") + text, file=self.stream, flush=True)
        if self.tty:
            print("\r" + self._line(), end="", file=self.stream, flush=True)

    def close(self):
        print(("\r" if self.tty else "") + self._line(), file=self.stream, flush=True)


# --- batch: one task per bag ---------------------------------------------------------------------


def estimate_one(bag, cfg, input_cfg, remaps, sigma_from_messages, estimates=None):
    """A bag's summary row (BATCH_COLUMNS but ``bag``): ``offline.estimate_bag``, as ``estimate`` runs it.

    The values are the last run's (a bag that loops holds several): the estimate it ends with.
    A bag that cannot be estimated (errors.FAILURES, or a file that cannot be written) is a failed
    row that says why, so one bad bag neither stops the others nor puts a traceback in a worker's
    log; anything else is a bug, raised (on Dask :func:`ordered_map` makes it a failed row too).
    ``estimates``: (path, frame_id, qos depth) to write the estimator node's outputs as a bag there
    (estimates_bag.py), whole or not at all, as ``estimate --out`` writes estimates.mcap.
    """
    try:
        with ExitStack() as stack:
            sink = None
            if estimates is not None:
                path, frame_id, depth = estimates
                sink = stack.enter_context(
                    EstimatesBag(stack.enter_context(staged(path)), frame_id, depth, cfg.cn_alpha)
                ).add
            result = estimate_bag(bag, cfg, input_cfg, remaps, sigma_from_messages, sink=sink)
    except (*FAILURES, OSError) as error:
        return dict(status="failed", reason=one_line(error), model=cfg.model)
    counts = result.counts
    row = dict(
        status="ok",
        reason="",
        model=cfg.model,
        runs=len(result.runs),
        **{k: counts[k] for k in ("samples", "nonfinite", "old", "duplicate", "stamp", "incomplete", "resets")},
    )
    run = result.runs[-1]
    if run.last is None:
        row.update(status="failed", reason="no estimate (fewer than two complete samples)", estimates=0)
        return row
    e = run.last
    row.update(parameter_cells(e), **run_cells(run))
    row.update(
        estimates=run.count,
        tf_s=run.held_tf,
        k=None if run.held_tf is None else run.k,
        cl=e.coefficients[0],
        cm_alpha=e.coefficients[1],
        cl_sigma=e.coefficient_sigmas[0],
        cm_alpha_sigma=e.coefficient_sigmas[1],
    )
    return row


# identify's methods: (cfg, offline.Run) -> Fit; output error starts from the run's own smoothed record.
FITS = {
    "output-error": lambda cfg, run: oe.fit(cfg, run.samples, x0=run.start),
    "filter-error": lambda cfg, run: fe.fit(cfg, run.samples),
}


def identify_row(bag, index, run, cfg, method="output-error"):
    """(identify.csv's row, the Fit or None) of a bag's ``index``-th run (offline.Run, kept, smoothed,
    with its samples): the ``method`` fit (:data:`FITS`) beside the filter's final estimate and the
    smoother's first, as ``identify`` and ``batch --method`` both write it. A fit that cannot be
    made (errors.FAILURES) is a row with converged 0 and the reason."""
    row = dict(bag=bag, run=index + 1, model=cfg.model, method=method, samples=len(run.samples))
    try:
        fit = FITS[method](cfg, run)
    except FAILURES as error:
        return {**row, "converged": 0, "reason": str(error)}, None
    row.update(
        converged=int(fit.converged),
        reason=fit.reason,
        unexplained=" ".join(fit.unexplained),
        iterations=fit.iterations,
        cost=fit.cost,
    )
    e, rts = run.last, run.smoothed[0]
    smoothed = dict(zip(("cl", "cm_alpha"), zip(rts.coefficients, rts.coefficient_sigmas)))
    for n, v, s, sc, ev, es in zip(
        fit.parameter_names, fit.values, fit.sigmas, fit.sigmas_corrected, e.values, e.sigmas
    ):
        rv, rs = smoothed.get(n, ("", ""))
        row.update(
            {
                n: v,
                n + "_crb": s,
                n + "_crb_corrected": sc,
                n + "_ekf": ev,
                n + "_ekf_sigma": es,
                n + "_rts": rv,
                n + "_rts_sigma": rs,
            }
        )
    row.update({f"{o}_rms": r for o, r in zip(fit.outputs, fit.rms)})
    row.update({f"{o}_r2": q for o, q in zip(fit.outputs, fit.r2)})
    return row, fit


def identify_failed(row):
    """Whether an identify.csv row is a failure (exit 1): not fitted, not converged, or no good fit."""
    return row.get("converged") != 1 or bool(row.get("unexplained"))


def identify_one(bag, cfg, input_cfg, remaps, sigma_from_messages, method="output-error"):
    """A bag's identify.csv rows, one per run (:func:`identify_row`), as ``identify`` fits them; one
    failed row saying why for a bag that cannot be read or fitted, as :func:`estimate_one`'s."""
    try:
        result = estimate_bag(bag, cfg, input_cfg, remaps, sigma_from_messages, keep=True, smoothing=True, samples=True)
        runs = [r for r in result.runs if r.last is not None]
        return [identify_row(bag, i, run, cfg, method)[0] for i, run in enumerate(runs)]
    except (*FAILURES, OSError) as error:
        return [dict(bag=bag, model=cfg.model, method=method, converged=0, reason=one_line(error))]


def run_batch(dask_client, bags, settings, done=None, task=estimate_one):
    """(bag, result, reason) of ``bags``, in their order, one ``task`` per bag (:func:`estimate_one`,
    :func:`identify_one`); ``done()`` as each bag ends. ``reason`` is None, or why the bag has no
    result: its settings raised (it is not sent) or its task was lost.

    ``settings(i, bag)``: the ``i``-th bag's arguments after the bag, as ``task`` takes them.
    """
    reasons, jobs = [], []  # None where a job's result goes, else the reason; the jobs, in order
    for i, bag in enumerate(bags):
        try:
            jobs.append((str(Path(bag).absolute()), *settings(i, bag)))
            reasons.append(None)
        except (*FAILURES, OSError) as error:  # the bag's own params file
            reasons.append(one_line(error))
    results = ordered_map(dask_client, task, jobs, None if done is None else (lambda i: done()))
    for bag, reason in zip(bags, reasons):
        result = None
        if reason is None:
            result, reason = next(results)
        elif done is not None:
            done()
        yield str(bag), result, reason


# --- montecarlo: runs in chunks of seeds -------------------------------------------------------


def montecarlo_runs(case, cfg, first, stop, random_initial, path=None):
    """Runs with seeds first..stop-1, as ``run_many`` runs them (one task): their rows, in order, as
    (keys, [values of a row]). ``path``: the one true flight every run measures (``run_one``'s).

    Tuples, not dicts, because the client unpickles every row while the workers wait: a dict per
    row carries its keys again and is an object more for the garbage collector to track.
    """
    rows = [
        r
        for seed in range(first, stop)
        for r in montecarlo.run_one(case, cfg, seed, random_initial, run=seed, path=path)
    ]
    keys = tuple(rows[0]) if rows else ()
    return keys, [tuple(r[k] for k in keys) for r in rows]


def run_montecarlo(dask_client, case, cfg, runs, random_initial=False, progress=None, path=None):
    """``montecarlo.run_many`` on Dask: the same rows, in the same order; ``progress(n)`` as n more runs end.
    ``path``: the one true flight every run measures (flown once, by JSBSim for instance).

    Without a client it is ``run_many`` itself, the reference. A task that fails is a FleetError:
    an ensemble with a run missing would be another ensemble.
    """
    if dask_client is None:
        return montecarlo.run_many(
            case, cfg, runs, random_initial, None if progress is None else (lambda i: progress(1)), path=path
        )
    threads = max(1, sum(dask_client.nthreads().values()))
    size = -(-runs // (CHUNKS_PER_THREAD * threads))  # ceil: at most CHUNKS_PER_THREAD chunks a thread
    chunks = [
        (case, cfg, first, min(first + size, runs + 1), random_initial, path) for first in range(1, runs + 1, size)
    ]
    rows = []
    results = ordered_map(
        dask_client,
        montecarlo_runs,
        chunks,
        None if progress is None else (lambda i: progress(chunks[i][3] - chunks[i][2])),
    )
    for chunk, (result, reason) in zip(chunks, results):
        if reason is not None:
            raise FleetError(f"Monte Carlo runs {chunk[2]} to {chunk[3] - 1}: {reason}")
        keys, values = result
        rows += [dict(zip(keys, v)) for v in values]
    return rows
