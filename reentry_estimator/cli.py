"""``reentry-estimator``: the offline command line (no ROS graph needed).

``paper`` runs the paper's Table 2 and Table 3 experiments and the 1976-atmosphere check,
prints them beside the paper's numbers, and with ``--out DIR`` writes CSV files.
``simulate`` writes a simulated flight as a rosbag2 MCAP bag; ``estimate`` runs the filter
over a bag (ours or a real flight's) and writes the estimate history as CSV and PNG; ``batch``
estimates many bags, and ``montecarlo`` flies many noise seeds, as tasks on Dask (fleet.py).
"""

import argparse
import csv
import math
import os
import secrets
import shutil
import sys
from contextlib import ExitStack
from pathlib import Path

from .executables import (
    deferred_signals,
    handle_signals,
    hold_signals,
    interrupted,
    interrupted_by,
    interruption,
    plain,
)

# Run as the command (the console script, or python -m): SIGINT and SIGTERM end it with one line
# and 130 / 143 from here on, before the imports below (numpy, scipy, numba: most of a second),
# held until main() has parsed its arguments. Imported by other code (tests), the signals are
# left as they are.
AS_COMMAND = __name__ == "__main__" or Path(sys.argv[0] if sys.argv else "").name == "reentry-estimator"
_starting = None
if AS_COMMAND:
    handle_signals(hold_after_first=True)  # a cleanup on the way out is not cut by a second one
    _starting = deferred_signals()
    _starting.__enter__()

from . import fleet  # noqa: E402 - after the signals
from .bag.writer import BagWriter  # noqa: E402
from .core import jsbsim_truth, paper  # noqa: E402 - JSBSim itself loads only when it flies
from .core.assembler import read_assembler  # noqa: E402
from .core.case import read_case, read_estimator, read_node_settings  # noqa: E402
from .core.errors import FAILURES  # noqa: E402
from .core.estimator import Estimator, flight_samples  # noqa: E402
from .core.flight_models import BIASES  # noqa: E402
from .core.health import LEVEL_NAMES  # noqa: E402
from .core.parameters import MODELS  # noqa: E402
from .core.params import ParameterError, load_params  # noqa: E402
from .core.truth import simulate  # noqa: E402
from .estimates_bag import EstimatesBag  # noqa: E402
from .messages import convert  # noqa: E402
from .messages.topics import parse_remaps, resolve_topic  # noqa: E402
from .offline import HEALTH_COLUMNS, estimate_bag, health_cells, parameter_cells, parameter_columns  # noqa: E402
from .plot import History, plot_history  # noqa: E402
from .share import config_dir  # noqa: E402
from .staging import staged  # noqa: E402


def write_csv(path, columns, rows):
    with open(path, "w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(columns)
        writer.writerows(["" if v is None else v for v in row] for row in rows)


def check_out(out):
    """``--out`` as a Path, once it is known to be usable as the folder of the outputs: an existing
    folder, or a path whose nearest existing parent is a writable folder. Nothing is created: the
    folder is made when there is something to write (:func:`staged`). A ValueError naming the path."""
    path = Path(out)
    probe = path
    while not probe.exists() and probe.parent != probe:
        probe = probe.parent
    if not probe.is_dir():
        raise ValueError(
            f"--out {path}: " + ("exists and is not a folder" if probe == path else f"{probe} is not a folder")
        )
    if not os.access(probe, os.W_OK | os.X_OK):
        raise ValueError(f"--out {path}: {probe} is not writable")
    return path


def cmd_paper(args):
    case, cfg, (groups, cn_alphas) = paper.load(*args.params_file)
    out = check_out(args.out) if args.out else None  # fail before the work, not after it
    truth_cma = case.aero.cm_alpha
    table2 = paper.run_table2(case, cfg, groups)
    print(paper.format_table2(groups, table2, truth_cma), end="\n\n")
    table3 = paper.run_table3(case, cfg, cn_alphas)
    print(paper.format_table3(table3), end="\n\n")
    print(paper.format_atmosphere(paper.run_atmosphere_check(case, cfg), truth_cma))
    if out:
        with staged(out / "table2.csv") as table2_csv, staged(out / "table3.csv") as table3_csv:
            write_csv(table2_csv, paper.TABLE2_COLUMNS, paper.table2_rows(groups, table2, truth_cma))
            write_csv(table3_csv, paper.TABLE3_COLUMNS, paper.table3_rows(table3))
        print(f"\nwrote {out / 'table2.csv'} and {out / 'table3.csv'}")
    return 0


HISTORY_COLUMNS = (
    "run",
    "stamp_ns",
    "t_s",
    "k",
    "cl",
    "cm_alpha",
    "cl_sigma",
    "cm_alpha_sigma",
    "cl_ratio",
    "cm_alpha_ratio",
    "eps_cl",
    "eps_cm_alpha",
    "convergence_index",
    "converged",
    "nis",
    "u",
    "v",
    "w",
    "p",
    "q",
    "r",
)


def check_new_bag(out):
    """``--out`` of ``simulate`` as a Path: nothing there yet, and a folder to make it in."""
    path = Path(out)
    if path.exists() or path.is_symlink():
        raise ValueError(f"--out {path}: already exists: refusing to overwrite it")
    check_out(path)
    return path


def aircraft_out(out):
    """Where ``simulate --engine jsbsim`` keeps the aircraft file it flew: in a bag folder, or
    beside a .mcap file, named after it."""
    return out / "aircraft.xml" if out.suffix != ".mcap" else out.with_suffix(".xml")


def cmd_simulate(args):
    case = read_case(load_params(*args.params_file))
    out = check_new_bag(args.out)  # before the work
    if args.engine == "truth":
        if (args.aircraft, args.integrator, args.rate) != (None, None, None):
            raise ValueError("--aircraft, --integrator and --rate are options of --engine jsbsim")
        flight = simulate(case)
    else:
        if out.suffix == ".mcap":
            check_new_bag(aircraft_out(out))
        options = dict(
            integrator=args.integrator or jsbsim_truth.DEFAULT_INTEGRATOR,
            rate=jsbsim_truth.DEFAULT_RATE if args.rate is None else args.rate,
        )
        flight = jsbsim_truth.simulate(case, aircraft=args.aircraft, **options)
        aircraft = Path(args.aircraft).read_text(encoding="utf-8") if args.aircraft else jsbsim_truth.aircraft_xml(case)
    samples = flight_samples(flight, args.start_time)
    # Written under a temporary folder beside it, then moved into place whole (a bag folder keeps
    # its name: its files are named after it); what an error leaves half-written is removed.
    out.parent.mkdir(parents=True, exist_ok=True)
    scratch = out.with_name(f".{out.name}.{secrets.token_hex(4)}.partial")
    scratch.mkdir()
    try:
        with BagWriter(scratch / out.name, compression=args.compression) as bag:
            for topic, cls in convert.FLIGHT_TOPICS.items():
                bag.add_topic(resolve_topic(topic), convert.type_name(cls))
            for k, sample in enumerate(samples):
                for topic, msg in convert.flight_messages(flight, samples, k).items():
                    bag.write(resolve_topic(topic), msg, sample.stamp)
        if args.engine == "jsbsim":
            aircraft_out(scratch / out.name).write_text(aircraft, encoding="utf-8")
            if out.suffix == ".mcap":
                check_new_bag(aircraft_out(out))
                os.rename(aircraft_out(scratch / out.name), aircraft_out(out))
        check_new_bag(out)
        os.rename(scratch / out.name, out)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    flown = (
        f"atmosphere {case.atmosphere}"
        if args.engine == "truth"
        else f"flown by JSBSim ({options['integrator']} at {options['rate']:g} Hz) in its own 1976 atmosphere"
        + ("" if case.atmosphere == "us1976" else f", not the case's {case.atmosphere}")
        + f"; aircraft file {aircraft_out(out)}"
    )
    print(
        f"wrote {args.out}: {len(samples)} samples of {len(convert.FLIGHT_TOPICS)} topics, "
        f"{case.duration} s at Dt = {case.dt} s, {flown}"
    )
    return 0


SMOOTHED_COLUMNS = ("cl_smoothed", "cm_alpha_smoothed", "cl_smoothed_sigma", "cm_alpha_smoothed_sigma")


def parameter_history_columns(names):
    """The estimates.csv columns of the estimated parameters ``names`` that HISTORY_COLUMNS does
    not already hold (those keep their place there)."""
    return tuple(c for c in parameter_columns(names) if c not in HISTORY_COLUMNS)


def history_row(run, e, status, cna, parameters, smoothed=None):
    """One estimates.csv row: HISTORY_COLUMNS, the ``parameters`` columns
    (:func:`parameter_history_columns`), SMOOTHED_COLUMNS with ``smoothed``, then the
    HEALTH_COLUMNS of the estimate's offline.Status ``status``."""
    cells = parameter_cells(e)
    row = (
        run + 1,
        e.stamp,
        e.t,
        e.k,
        *e.coefficients,
        *e.coefficient_sigmas,
        e.coefficients[0] / cna,
        e.coefficients[1] / cna,
        *e.eps,
        e.convergence_index,
        int(e.converged),
        e.nis,
        *e.state,
        *(cells[c] for c in parameters),
    )
    if smoothed is not None:
        row += (*smoothed.coefficients, *smoothed.coefficient_sigmas)
    return row + health_cells(e, status)


def convergence_text(run):
    """When a run converged, by the rule of Tf: 'Tf' only when the flag held from its first
    setting to the end; a flag that fell is said to have, when, and whether it came back."""
    if run.tf is None:
        return "not converged"
    if run.held_tf is not None:
        return f"Tf {run.tf:.3f} s (k = {run.k})"
    times = "" if run.losses == 1 else f" {run.losses} times, last"
    end = "not converged at the end" if run.since is None else f"converged again from {run.since:.3f} s to the end"
    return f"converged at {run.tf:.3f} s (k = {run.k}) but lost it{times} at {run.lost:.3f} s, {end}: no Tf"


def final_lines(e, status):
    """The final lines of a run ending with Estimate ``e``: its health (offline.Status
    ``status``, as /diagnostics has it: the level and message first, so that an estimate the
    health does not trust is never shown as if it were), every estimated parameter with its
    sigma, prior sigma, ratio over CN_alpha (coefficients) and whether the data identified it,
    then the correlation matrix of the parameters."""
    implausible, outlier = status.rejected
    updated = "updated" if e.excited else "held (the incidence not resolved from zero)"
    lines = [
        f"    final, t = {e.t:.3f} s, {LEVEL_NAMES[status.level]} {status.message}; ratios over the filter's "
        f"CN_alpha {e.layout.cn_alpha:g}:",
        f"      {'parameter':<10} {'unit':<5} {'value':>12} {'sigma':>9} {'prior':>9} {'ratio':>12} {'sigma':>9}",
    ]
    for name, v, sd, s0, r, rs, ok in zip(
        e.names, e.values, e.sigmas, e.prior_sigmas, e.ratios, e.ratio_sigmas, e.identified
    ):
        ratio = f"{'-':>12} {'-':>9}" if math.isnan(r) else f"{r:>12.6g} {rs:>9.2g}"
        unit = "m/s^2" if name in BIASES else "-"
        lines.append(
            f"      {name:<10} {unit:<5} {v:>12.6g} {sd:>9.2g} {s0:>9.3g} {ratio}  {convert.identification(ok)}"
        )
    corr = e.correlation.tolist()
    lines.append(f"    {'correlation':<16} " + " ".join(f"{n:>9}" for n in e.names))
    lines += [f"      {a:<14} " + " ".join(f"{c:>9.3f}" for c in corr[i][: i + 1]) for i, a in enumerate(e.names)]
    lines.append(
        f"    health: state jumps {status.jumps}, rejected samples: implausible {implausible}, outlier "
        f"{outlier}; Cm_alpha {updated}; mean NIS {e.nis_mean:.1f} (limit {e.nis_limit:.1f}), mean whitened "
        f"innovation {e.mean_chi2:.1f} (limit {e.mean_limit:.1f}): {'consistent' if e.consistent else 'inconsistent'}"
    )
    return lines


def estimate_settings(params, model=None):
    """(estimator config, input config, measurement sigmas from the messages?) from loaded params
    and a --model override: what ``estimate`` and ``batch`` hand to ``offline.estimate_bag``."""
    if model:
        params = {**params, "estimator.model": model}
    return (
        read_estimator(params),
        read_assembler(params),
        params.get("estimator_node.measurement_sigma_source") == "messages",
    )


def cmd_estimate(args):
    """0: estimated; 1: no estimate (as ``batch`` counts a failed bag); 2: a usage, parameter or bag error.

    Nothing in ``--out`` is touched until the first estimate: estimates.csv is written beside
    itself under a temporary name and renamed into place once complete, so an error leaves an
    earlier run's files as they were; estimates.mcap, the estimator node's outputs as a bag
    (estimates_bag.py), likewise."""
    params = load_params(*args.params_file)
    cfg, input_cfg, sigma_from_messages = estimate_settings(params, args.model)
    node = read_node_settings(params)
    out = check_out(args.out) if args.out else None
    cna = cfg.cn_alpha
    parameters = parameter_history_columns(Estimator(cfg).layout.names)
    histories = []
    with ExitStack() as stack:

        def open_outputs(columns):
            handle = stack.enter_context(
                open(stack.enter_context(staged(out / "estimates.csv")), "w", newline="", encoding="utf-8")
            )
            rows = csv.writer(handle)
            rows.writerow(columns)
            bag = stack.enter_context(
                EstimatesBag(stack.enter_context(staged(out / "estimates.mcap")), node.frame_id, node.qos_depth, cna)
            )
            return rows, bag

        if args.smooth:
            # The smoother needs each run whole: estimate, then write the rows with their smoothed values.
            result = estimate_bag(
                args.bag,
                cfg,
                input_cfg,
                args.remap,
                sigma_from_messages,
                keep=True,
                smoothing=True,
                salvage=args.salvage,
            )
            if out and any(run.estimates for run in result.runs):
                rows, bag = open_outputs(HISTORY_COLUMNS + parameters + SMOOTHED_COLUMNS + HEALTH_COLUMNS)
                for i, run in enumerate(result.runs):
                    histories.append(History())
                    for e, sm, status in zip(run.estimates, run.smoothed, run.statuses):
                        histories[i].add(e, sm)
                        rows.writerow(history_row(i, e, status, cna, parameters, sm))
                        bag.add(i, e, status)
        else:
            sink = None
            if out:
                rows = bag = None

                def write(run, e, status):  # stream: a long bag never sits in memory
                    nonlocal rows, bag
                    if rows is None:  # the first estimate: now there is something to write
                        rows, bag = open_outputs(HISTORY_COLUMNS + parameters + HEALTH_COLUMNS)
                    if run == len(histories):
                        histories.append(History())
                    histories[run].add(e)
                    rows.writerow(history_row(run, e, status, cna, parameters))
                    bag.add(run, e, status)

                sink = write
            result = estimate_bag(
                args.bag, cfg, input_cfg, args.remap, sigma_from_messages, sink=sink, salvage=args.salvage
            )
    counts = result.counts
    print(f"{args.bag}: {cfg.model} model, inputs {', '.join(f'{n} <- {t}' for n, t in result.topics.items())}")
    print(
        f"  samples used {counts['samples']}, dropped: nonfinite {counts['nonfinite']}, old {counts['old']}, "
        f"duplicate {counts['duplicate']}, stamp {counts['stamp']}, incomplete {counts['incomplete']}; "
        f"resets {counts['resets']}"
    )
    for i, run in enumerate(result.runs):
        label = f"run {i + 1}" if len(result.runs) > 1 else "run"
        e = run.last
        if e is None:
            print(f"  {label}: no estimate (fewer than two complete samples)")
            continue
        print(
            f"  {label}: {run.count} estimates over {e.t:.2f} s, {convergence_text(run)}, Tc {run.tc * 1e3:.2f} ms"
            + ("" if run.held_tf is None else f", Tc/Tf {run.tc / run.tf:.5f}")
        )
        if run.at_convergence is not None:
            c = run.at_convergence
            where = dict(zip(c.names, zip(c.values, c.identified)))
            at = "at convergence" if run.held_tf is not None else f"at the first convergence, t = {c.t:.3f} s"
            print(
                f"    {at}: "
                + ", ".join(
                    f"{label} {where[n][0]:.6g}" + ("" if where[n][1] else " (not identified)")
                    for label, n in (("Cl", "cl"), ("Cm_alpha", "cm_alpha"))
                    if n in where
                )
            )
        print("\n".join(final_lines(e, run.status)))
        if result.truth is not None:
            cl, cma, cn_alpha = result.truth
            print(
                f"    truth: Cl {cl:g}, Cm_alpha {cma:g}, CN_alpha {cn_alpha:g} (ratios {cl / cn_alpha:.6g}, "
                f"{cma / cn_alpha:.6g})"
            )
        if run.smoothed:
            first = run.smoothed[0]
            print(
                f"    smoothed, at the first estimate: Cl {first.coefficients[0]:.6g} +- "
                f"{first.coefficient_sigmas[0]:.2g}, Cm_alpha {first.coefficients[1]:.6g} +- "
                f"{first.coefficient_sigmas[1]:.2g} (the filter's there: Cm_alpha "
                f"{run.estimates[0].coefficients[1]:.6g} +- {run.estimates[0].coefficient_sigmas[1]:.2g})"
            )
        if out and i < len(histories):
            png = out / ("estimates.png" if i == 0 else f"estimates_run{i + 1}.png")
            with staged(png) as tmp:
                plot_history(histories[i], tmp, f"{Path(args.bag).name}: {cfg.model} model", result.truth, run.held_tf)
            print(f"    wrote {png}")
    if all(run.last is None for run in result.runs):
        print("  no estimate" + (f": nothing written to {out}" if out else ""))
        return 1
    if out:
        print(f"  wrote {out / 'estimates.csv'} and {out / 'estimates.mcap'}")
    return 0


def beside(bag):
    """The params file that goes with a bag: BAG.yaml beside a bag folder, NAME.yaml beside NAME.mcap."""
    path = Path(bag)
    return path.with_name((path.stem if path.suffix == ".mcap" else path.name) + ".yaml")


def params_among_bags(bags):
    """The arguments among ``bags`` that are the params file beside another of them (what
    ``--bag-params`` reads): a shell glob such as ``bags/table2_group*`` gives both."""
    own = {os.path.abspath(beside(b)) for b in bags}
    return [b for b in bags if os.path.abspath(b) in own and Path(b).is_file()]


def estimates_bags(out, bags):
    """{row: OUT/estimates/ROW_NAME.mcap} of ``bags``: ROW the bag's row in summary.csv (from 1, as
    wide as the last, so that a listing sorts as the summary), NAME the bag's (as :func:`beside`
    names its params file). The row keeps apart bags of one name (a/x, b/x, or one bag given twice)."""
    width = len(str(len(bags)))
    return {i: out / "estimates" / f"{i + 1:0{width}d}_{beside(bag).stem}.mcap" for i, bag in enumerate(bags)}


def cmd_batch(args):
    """Every bag estimated as a Dask task: summary.csv, one row per bag in the order given, and each
    bag's estimates bag (the estimator node's outputs, as ``estimate`` writes estimates.mcap) in
    OUT/estimates (:func:`estimates_bags`); exit 1 if any failed."""
    params = load_params(*args.params_file)
    common = estimate_settings(params, args.model)  # bad parameters: fail before the work
    parse_remaps(args.remap)
    fleet.check_cluster(args.scheduler, args.workers)
    out = check_out(args.out)
    if args.bag_params:
        skipped = params_among_bags(args.bag)
        if skipped:
            n = len(skipped)
            print(
                f"batch: skipping {n} params file{'s' if n != 1 else ''} given among the bags "
                f"(--bag-params reads each beside its bag): {', '.join(skipped)}",
                file=sys.stderr,
            )
            args.bag = [b for b in args.bag if b not in skipped]

    if args.method != "filter":
        return batch_output_error(args, params, common, out)
    estimates = estimates_bags(out, args.bag)
    common_node = read_node_settings(params)

    def settings(i, bag):
        own = beside(bag) if args.bag_params else None
        # Layered as load_params layers files (later keys win), without parsing the common ones again.
        layered = {**params, **load_params(str(own))} if own is not None and own.is_file() else None
        cfg, input_cfg, sigma_from_messages = common if layered is None else estimate_settings(layered, args.model)
        node = common_node if layered is None else read_node_settings(layered)
        return cfg, input_cfg, args.remap, sigma_from_messages, (estimates[i], node.frame_id, node.qos_depth)

    failed = 0
    with fleet.client(args.scheduler, args.workers) as client:
        progress = fleet.Progress(len(args.bag), "bags")

        def rows():
            nonlocal failed
            for bag, result, reason in fleet.run_batch(client, args.bag, settings, progress.add):
                row = dict(bag=bag, **(result if reason is None else dict(status="failed", reason=reason)))
                if row["status"] != "ok":
                    failed += 1
                    progress.note(f"  FAILED {row['bag']}: {row['reason']}")
                yield [row.get(c) for c in fleet.BATCH_COLUMNS]

        with staged(out / "summary.csv") as summary:  # in place only once complete
            write_csv(summary, fleet.BATCH_COLUMNS, rows())
        progress.close()
        ran = fleet.where(client)
    print(
        f"batch: {len(args.bag)} bags, {len(args.bag) - failed} estimated, {failed} failed ({ran}); "
        f"wrote {out / 'summary.csv'}"
        + (f" and the estimates bags in {out / 'estimates'}" if failed < len(args.bag) else "")
    )
    return 1 if failed else 0


def batch_output_error(args, params, common, out):
    """``batch --method output-error`` (or ``filter-error``): every bag fitted as ``identify`` fits
    it (fleet.identify_one), one Dask task per bag, into OUT/identify.csv (identify's columns, the
    bags in the order given); exit 1 if any fit failed, did not converge or is no good fit, as
    identify's."""
    cfg = common[0]
    check_flight_form(cfg)
    columns = identify_columns(Estimator(cfg).layout.names)

    def settings(i, bag):
        own = beside(bag) if args.bag_params else None
        layered = (
            estimate_settings({**params, **load_params(str(own))}, args.model)
            if own is not None and own.is_file()
            else common
        )
        check_flight_form(layered[0])
        return layered[0], layered[1], args.remap, layered[2], args.method

    failed = count = 0
    with fleet.client(args.scheduler, args.workers) as client:
        progress = fleet.Progress(len(args.bag), "bags")

        def rows():
            nonlocal failed, count
            for bag, result, reason in fleet.run_batch(
                client, args.bag, settings, progress.add, task=fleet.identify_one
            ):
                for row in (
                    result
                    if reason is None
                    else [dict(model=cfg.model, method=args.method, converged=0, reason=reason)]
                ):
                    row = {**row, "bag": bag}  # as given, not the task's absolute path
                    count += 1
                    if fleet.identify_failed(row):
                        failed += 1
                        progress.note(
                            f"  FAILED {bag}"
                            + (f" run {row['run']}" if row.get("run") else "")
                            + ": "
                            + (row.get("reason") or f"no good fit: {row['unexplained']} unexplained")
                        )
                    yield [row.get(c) for c in columns]

        with staged(out / "identify.csv") as table:  # in place only once complete
            write_csv(table, columns, rows())
        progress.close()
        ran = fleet.where(client)
    print(
        f"batch, {args.method.replace('-', ' ')}: {len(args.bag)} bags, {count} fits, {failed} not converged, "
        f"no good fit or not fitted ({ran}); wrote {out / 'identify.csv'}"
    )
    return 1 if failed else 0


def montecarlo_output_error(args, case, cfg, out):
    """``montecarlo --method output-error`` (or ``filter-error``): N flights fitted by that method
    (core/output_error.run_one, with core/filter_error.fit_run as its fitter for filter error) as
    Dask tasks of a few runs each (fleet.ordered_map, in seed order, so any cluster gives the rows
    of ``--workers 0``): identify_runs.csv and identify_summary.csv. Exit 1 if a fit did not converge."""
    from .core import filter_error as fe
    from .core import output_error as oe

    fitter = fe.fit_run if args.method == "filter-error" else None

    with fleet.client(args.scheduler, args.workers) as client:
        threads = 1 if client is None else max(1, sum(client.nthreads().values()))
        size = -(-args.runs // (fleet.CHUNKS_PER_THREAD * threads))
        chunks = [
            (case, cfg, first, min(first + size, args.runs + 1), args.random_initial, fitter)
            for first in range(1, args.runs + 1, size)
        ]
        progress = fleet.Progress(args.runs, "runs")
        rows = []
        results = fleet.ordered_map(client, oe.run_chunk, chunks, lambda i: progress.add(chunks[i][3] - chunks[i][2]))
        for chunk, (result, reason) in zip(chunks, results):
            if reason is not None:
                raise fleet.FleetError(f"Monte Carlo runs {chunk[2]} to {chunk[3] - 1}: {reason}")
            keys, values = result
            rows += [dict(zip(keys, v)) for v in values]
        progress.close()
    columns = oe.run_columns(cfg.model, Estimator(cfg).layout.names)
    summary = oe.summarize(rows, cfg.model)
    with staged(out / "identify_runs.csv") as runs_csv, staged(out / "identify_summary.csv") as summary_csv:
        write_csv(runs_csv, columns, ([r.get(c) for c in columns] for r in rows))
        write_csv(summary_csv, oe.SUMMARY_COLUMNS, ([s.get(c) for c in oe.SUMMARY_COLUMNS] for s in summary))
    failed = sum(r["converged"] != 1 for r in rows)
    print(f"Monte Carlo, {args.method.replace('-', ' ')}: {cfg.model} model, {args.runs} runs, {failed} not converged")
    print(f"  {'parameter':<22} {'error mean':>12} {'error sd':>10} {'CRB':>10} {'NEES':>6} {'corrected':>9}  band")
    for s in summary:
        mean = (
            ""
            if s["parameter"] == "vector"
            else f"{s['error_mean']:>12.4g} {s['error_sd']:>10.3g} {s['crb_mean']:>10.3g}"
        )
        print(
            f"  {s['judged']:<22} {mean:>34} {s['nees']:>6.2f} {s['nees_corrected']:>9.2f}  "
            f"{s['nees_lo']:.2f}-{s['nees_hi']:.2f}"
        )
    print(f"wrote {out / 'identify_runs.csv'}, {out / 'identify_summary.csv'}")
    return 1 if failed else 0


def cmd_montecarlo(args):
    """N runs (noise seeds 1..N) of the filter against the truth, as Dask tasks: runs.csv, summary.csv and two plots.

    Exit 1 if any run failed (each is a row with its seed and reason; the others go on), as
    ``batch`` does for a failed bag."""
    from .core import montecarlo
    from .plot_montecarlo import plot_consistency, plot_histories

    if args.runs < 1:
        raise ValueError(f"--runs {args.runs}: needs at least one run")
    params = load_params(*args.params_file)
    if args.model:
        params["estimator.model"] = args.model
    case, cfg = read_case(params), read_estimator(params)
    fleet.check_cluster(args.scheduler, args.workers)
    out = check_out(args.out)  # fail before the work, not after it
    if args.method != "filter":
        if args.engine != "truth":
            raise ValueError(f"--engine {args.engine}: --method {args.method} flies the project's truth only")
        return montecarlo_output_error(args, case, cfg, out)
    path = jsbsim_truth.fly(case) if args.engine == "jsbsim" else None  # one flight, noise per seed
    with fleet.client(args.scheduler, args.workers) as client:
        progress = fleet.Progress(args.runs, "runs")
        rows = fleet.run_montecarlo(client, case, cfg, args.runs, args.random_initial, progress.add, path=path)
        progress.close()
    summary = montecarlo.summarize(rows, args.runs)
    with ExitStack() as stack:  # the four in place together, once all are written
        runs_csv, summary_csv, histories_png, consistency_png = (
            stack.enter_context(staged(out / f))
            for f in ("runs.csv", "summary.csv", "histories.png", "consistency.png")
        )
        montecarlo.write_runs_csv(runs_csv, rows)
        montecarlo.write_summary_csv(summary_csv, summary)
        plot_histories(rows, histories_png)
        plot_consistency(rows, consistency_png, args.runs)
    start_from = "truth + N(0, P0) draw" if args.random_initial else "config (initial_estimate.*)"
    flown = "" if path is None else ", flown once by JSBSim"
    print(
        montecarlo.format_summary(
            summary,
            f"Monte Carlo: {cfg.form} form, {cfg.model} model, {args.runs} runs{flown}, "
            f"initial estimate {start_from}; Cm_alpha true {case.aero.cm_alpha:g}",
        )
    )
    print(f"wrote {', '.join(str(out / f) for f in ('runs.csv', 'summary.csv', 'histories.png', 'consistency.png'))}")
    return 1 if summary[0]["failed"] else 0


def cmd_plot(args):
    """Overlay estimates.csv files (e.g. both models' of one bag) as the paper's Figs. 4-5 in
    ``--out``, and every estimated parameter with the final correlations in ``--parameters``."""
    from . import plot_compare
    from .plot import plot_overlay

    labels = args.label or []
    if len(labels) > len(args.csv):
        raise ValueError(f"--label given {len(labels)} times for {len(args.csv)} CSV files")
    labels += [Path(c).parent.name or Path(c).stem for c in args.csv[len(labels) :]]
    outs = [Path(p) for p in (args.out, args.parameters) if p]
    for out in outs:
        check_out(out.parent)  # before the work
    runs = [plot_compare.read_run(c, args.run) for c in args.csv]
    truth = None
    if args.truth:
        case = read_case(load_params(*args.params_file))
        truth = {
            **{n: getattr(case.aero, n) for n in ("cx", "cl", "cm_alpha", "cm_q", "cm_0", "cm_alpha3")},
            **dict(zip(BIASES, case.specific_force_bias)),
        }
    title = " vs ".join(labels) + (f", run {args.run}" if args.run != 1 else "")
    with ExitStack() as stack:  # in place together, once both are written
        tmps = [stack.enter_context(staged(p)) for p in outs]
        plot_overlay(
            [(label, plot_compare.history(c), plot_compare.held_tf(c)) for label, c in zip(labels, runs)],
            tmps[0],
            title,
            None if truth is None else (truth["cl"], truth["cm_alpha"]),
        )
        if args.parameters:
            plot_compare.plot_parameters(list(zip(labels, runs)), tmps[1], truth)
    print(f"wrote {', '.join(map(str, outs))}")
    return 0


def identify_columns(names):
    """identify.csv's columns for the estimated parameters ``names``: the run, the fit's state and
    statistics, per parameter its output-error value, Cramer-Rao bound (raw and corrected for
    coloured residuals), the filter's final estimate and sigma, the smoother's (Cl and Cm_alpha,
    at the first sample, conditioned on the whole record), and per output the residual RMS and R^2."""
    from .core.output_error import OUTPUTS

    per = ("", "_crb", "_crb_corrected", "_ekf", "_ekf_sigma", "_rts", "_rts_sigma")
    return (
        ("bag", "run", "model", "method", "samples", "converged", "reason", "unexplained", "iterations", "cost")
        + tuple(n + s for n in names for s in per)
        + tuple(f"{o}_{s}" for o in OUTPUTS for s in ("rms", "r2"))
    )


def check_flight_form(cfg):
    """Output error fits the flight-form models only: a ParameterError for another form."""
    if cfg.form != "flight":
        raise ParameterError(f"parameter 'estimator.form' = {cfg.form!r}: identify fits the flight-form models")


def cmd_identify(args):
    """Output error over each bag's runs beside the filter: identify.csv, a fit plot per run and a
    comparison table. 0: every fit converged and explains its outputs to their noise; 1: a fit did
    not converge, left outputs unexplained (named) or a bag could not be fitted (said why, its
    row written); 2: a usage or parameter error, nothing written. Beside each bag's fits, the
    filter's run as the estimator node publishes it: OUT/<bag>_estimates.mcap, as estimate's."""
    from .plot_identify import plot_fit

    params = load_params(*args.params_file)
    cfg, input_cfg, sigma_from_messages = estimate_settings(params, args.model)
    node = read_node_settings(params)
    check_flight_form(cfg)
    parse_remaps(args.remap)
    out = check_out(args.out)
    names = Estimator(cfg).layout.names
    columns = identify_columns(names)
    # Filter error is shown beside output error (the comparison table), and judged alone.
    methods = ("output-error", "filter-error") if args.method == "filter-error" else ("output-error",)
    what = args.method.replace("-", " ")
    residuals = "innovations" if args.method == "filter-error" else "residuals"
    rows, failed = [], 0
    with ExitStack() as stack:
        for bag in args.bag:
            try:
                result = estimate_bag(
                    bag,
                    cfg,
                    input_cfg,
                    args.remap,
                    sigma_from_messages,
                    keep=True,
                    smoothing=True,
                    salvage=args.salvage,
                    samples=True,
                )
            except FAILURES as error:
                failed += 1
                print(f"{bag}: not fitted: {error}")
                rows += [dict(bag=bag, model=cfg.model, method=m, converged=0, reason=str(error)) for m in methods]
                continue
            runs = [r for r in result.runs if r.last is not None]
            stem = Path(bag).stem if Path(bag).suffix == ".mcap" else Path(bag).name
            if runs:
                with EstimatesBag(
                    stack.enter_context(staged(out / f"{stem}_estimates.mcap")),
                    node.frame_id,
                    node.qos_depth,
                    cfg.cn_alpha,
                ) as estimates:
                    for i, run in enumerate(runs):
                        for e, status in zip(run.estimates, run.statuses):
                            estimates.add(i, e, status)
            for i, run in enumerate(runs):
                label = f"{bag}" + (f" run {i + 1}" if len(runs) > 1 else "")
                made = {m: fleet.identify_row(bag, i, run, cfg, m) for m in methods}
                rows += [r for r, _ in made.values()]
                fits = {m: f for m, (_, f) in made.items()}
                row, fit = made[args.method]
                failed += fleet.identify_failed(row)
                if fit is None:
                    print(f"{label}: {what} not fitted: {row['reason']}")
                    continue
                e = run.last
                print(
                    f"{label}: {cfg.model} model, {len(run.samples)} samples over {fit.t[-1]:.2f} s; {what} "
                    + (
                        f"converged in {fit.iterations} iterations, cost {fit.cost:.6g}"
                        if fit.converged
                        else f"NOT converged ({fit.reason}): its values below are no fit"
                    )
                )
                if fit.unexplained:
                    excess = ", ".join(f"{x:.3g}" for o, x in zip(fit.outputs, fit.excess) if o in fit.unexplained)
                    print(
                        f"  NO GOOD FIT: the {residuals} of {', '.join(fit.unexplained)} exceed the measurement noise "
                        f"assumed (variance x {excess}): the model does not follow this flight, its values below "
                        f"are not its coefficients"
                    )
                for other, f in fits.items():  # the comparison's other method, in a line
                    if other != args.method:
                        state = "not fitted" if f is None else "converged" if f.converged else "NOT converged"
                        if f is not None and f.unexplained:
                            state += f", NO GOOD FIT ({', '.join(f.unexplained)} unexplained)"
                        print(f"  {other.replace('-', ' ')} beside it: {state}")
                print(
                    f"  {'parameter':<10} {'EKF final':>24} {'RTS (at t0)':>24}"
                    + "".join(f" {m.replace('-', ' ') + ' +- CRB (corrected)':>36}" for m in methods)
                )
                for j, (n, ev, es) in enumerate(zip(names, e.values, e.sigmas)):
                    rv, rs = row[n + "_rts"], row[n + "_rts_sigma"]
                    rts_text = f"{rv:>12.6g} +- {rs:<8.2g}" if rv != "" else f"{'-':>24}"
                    cells = "".join(
                        f" {'-':>36}"
                        if f is None
                        else f" {f.values[j]:>14.6g} +- {f.sigmas[j]:<8.2g} {f'({f.sigmas_corrected[j]:.2g})':<10}"
                        for f in fits.values()
                    )
                    print(f"  {n:<10} {ev:>12.6g} +- {es:<8.2g} {rts_text}{cells}")
                print(
                    f"  {residuals} RMS (R^2): "
                    + ", ".join(f"{o} {r:.3g} ({q:.4f})" for o, r, q in zip(fit.outputs, fit.rms, fit.r2))
                )
                png = out / f"{stem}{'' if i == 0 else f'_run{i + 1}'}_fit.png"
                plot_fit(fit, stack.enter_context(staged(png)), label, what, residuals)
                print(f"  wrote {png}")
        with staged(out / "identify.csv") as table:
            write_csv(table, columns, ([row.get(c) for c in columns] for row in rows))
    judged = sum(row["method"] == args.method for row in rows)  # the method judged, not the one fitted beside it
    print(f"identify: {judged} fits, {failed} not converged or not fitted; wrote {out / 'identify.csv'}")
    return 1 if failed else 0


def cmd_watch(args):
    from .nodes.watch import run  # rclpy is imported only by the one command that needs it

    return run(args)


CASE_FILES = ("table1.yaml",)
ESTIMATOR_FILES = ("table1.yaml", "estimator.yaml")
PAPER_FILES = ("table1.yaml", "estimator.yaml", "paper.yaml")


def add_params_file(p, defaults):
    """--params-file, the same for every command that reads parameters: each file layered on the
    package's ``defaults`` (names in config/), later files winning, as ``--ros-args --params-file``
    layers a node's; a one-line override is then a complete configuration."""
    p.add_argument(
        "--params-file",
        action="append",
        default=[],
        metavar="FILE",
        help=f"params file layered on {', '.join(f'config/{n}' for n in defaults)} (repeatable, later files win)",
    )
    p.set_defaults(default_params=defaults)


def params_layers(args):
    """The params files of a command in layering order: the package's defaults, then --params-file's."""
    return [str(config_dir() / name) for name in args.default_params] + args.params_file


def add_estimator_arguments(p, remap):
    """--params-file and --model (and --remap, for the commands that read bags): the same in each."""
    add_params_file(p, ESTIMATOR_FILES)
    p.add_argument("--model", choices=MODELS, help="overrides estimator.model")
    if remap:
        p.add_argument(
            "--remap",
            action="append",
            default=[],
            metavar="FROM:=TO",
            help="take an input from another topic, e.g. /imu/data:=/imu",
        )


def add_cluster_arguments(p):
    p.add_argument(
        "--workers",
        type=int,
        metavar="N",
        help="worker processes of the embedded Dask cluster (default: one per core); 0: serially, in this process",
    )
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="run on the Dask cluster of this scheduler (e.g. tcp://host:8786) instead",
    )


def build_parser():
    parser = argparse.ArgumentParser(prog="reentry-estimator", description=plain(__doc__.splitlines()[0]))
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("paper", help="reproduce the paper's Tables 2 and 3")
    add_params_file(p, PAPER_FILES)
    p.add_argument("--out", help="directory for table2.csv and table3.csv")
    p.set_defaults(func=cmd_paper)
    p = sub.add_parser("simulate", help="write a simulated flight as a rosbag2 MCAP bag")
    add_params_file(p, CASE_FILES)
    p.add_argument("--out", required=True, help="bag folder to create, or a path ending in .mcap")
    p.add_argument("--compression", choices=("none", "zstd", "lz4"), default="zstd")
    p.add_argument("--start-time", type=float, default=0.0, help="stamp of the first sample, s")
    p.add_argument(
        "--engine",
        choices=("truth", "jsbsim"),
        default="truth",
        help="what flies the case: the project's flat-earth 6-DOF (truth), or JSBSim (round, "
        "rotating Earth, its own 1976 atmosphere; the aircraft file it flew is kept beside the bag)",
    )
    p.add_argument(
        "--aircraft",
        help="JSBSim aircraft file to fly instead of the one made from the case "
        "(--engine jsbsim; the initial state, sampling and noise stay the case's)",
    )
    p.add_argument(
        "--integrator",
        choices=tuple(jsbsim_truth.INTEGRATORS),
        help=f"JSBSim's integrator of rates and positions (--engine jsbsim; default {jsbsim_truth.DEFAULT_INTEGRATOR})",
    )
    p.add_argument(
        "--rate",
        type=float,
        help="JSBSim's integration rate, Hz (--engine jsbsim; default "
        f"{jsbsim_truth.DEFAULT_RATE:g}; Dt must be a whole number of its steps)",
    )
    p.set_defaults(func=cmd_simulate)
    p = sub.add_parser(
        "estimate",
        help="run the filter over a bag, without a ROS graph",
        description="Run the filter over a bag, without a ROS graph. Exit code 0 when it "
        "estimated; exit code 1 when it produced no estimate (fewer than two "
        "complete samples: batch counts that as a failed bag) and wrote nothing; "
        "exit code 2 for a usage, parameter or bag error, with nothing in --out "
        "touched. Each run's final estimate is printed under the health the "
        "estimator node publishes for it (OK converged, WARN converging, ERROR "
        "inconsistent ...; the state jumps, rejected samples and mean NIS), which "
        "estimates.csv holds for every estimate. Tf (first sample to convergence) is "
        "given only when the convergence flag held from it to the end of the run; "
        "one that fell is said to have: when it first converged, when it last lost "
        "it, and whether it came back.",
    )
    p.add_argument("bag", help="a .mcap file, a bag folder, or a folder of split .mcap files")
    add_estimator_arguments(p, remap=True)
    p.add_argument(
        "--out",
        help="directory for the history (CSV), its plot (PNG), and estimates.mcap: the "
        "estimator node's output topics as a rosbag2 bag, stamped as the node "
        "stamps them (open it beside the input bag in Foxglove or PlotJuggler)",
    )
    p.add_argument(
        "--smooth",
        action="store_true",
        help="add a fixed-interval Rauch-Tung-Striebel pass: smoothed estimates and sigmas in "
        "the CSV and on the plot (holds each run in memory)",
    )
    p.add_argument(
        "--salvage",
        action="store_true",
        help="estimate from what a damaged bag still holds, warning what was lost (default: refuse it)",
    )
    p.set_defaults(func=cmd_estimate)
    p = sub.add_parser(
        "montecarlo",
        help="N simulated flights through the filter: bias and consistency",
        description="N simulated flights through the filter: bias and consistency. A run that "
        "fails is a row of runs.csv with its seed and reason, the others go on; "
        "exit code 1 if any failed, 2 on a usage or parameter error.",
    )
    p.add_argument("--runs", type=int, required=True, help="number of runs (noise seeds 1..N)")
    p.add_argument("--out", required=True, help="directory for runs.csv, summary.csv and the PNG plots")
    add_estimator_arguments(p, remap=False)
    p.add_argument(
        "--random-initial",
        action="store_true",
        help="start each run at the truth plus a draw from N(0, P0) (the paper's Fig. 6)",
    )
    p.add_argument(
        "--method",
        choices=("filter", "output-error", "filter-error"),
        default="filter",
        help="output-error: fit each flight by output error instead (identify's fit, started from "
        "the filter's smoothed t0); filter-error: by filter error (started from the filter's final "
        "estimate): identify_runs.csv and identify_summary.csv",
    )
    p.add_argument(
        "--engine",
        choices=("truth", "jsbsim"),
        default="truth",
        help="what flies the case: the project's truth, or JSBSim once (as simulate --engine jsbsim "
        "with its defaults), each run's noise on that one flight",
    )
    add_cluster_arguments(p)
    p.set_defaults(func=cmd_montecarlo)
    p = sub.add_parser(
        "batch",
        help="estimate many bags as Dask tasks: one summary row per bag",
        description="Estimate many bags as Dask tasks, as estimate does: summary.csv, one row "
        "per bag, with its last run's final estimate, convergence and health; tf_s "
        "and k only where the convergence flag held to the end (first_converged_s, "
        "last_lost_s and converged_since_s say when it did what).",
    )
    p.add_argument("bag", nargs="+", help="bags: .mcap files, bag folders, or folders of split .mcap files")
    p.add_argument(
        "--out",
        required=True,
        help="directory for summary.csv and estimates/ROW_NAME.mcap, each "
        "bag's estimates bag (as estimate --out writes estimates.mcap; "
        "ROW its row in summary.csv, NAME its name)",
    )
    add_estimator_arguments(p, remap=True)
    p.add_argument(
        "--bag-params",
        action="store_true",
        help="layer each bag's own params file on top, BAG.yaml beside it (as in bags/), when there "
        "is one; such a file given among the bags (bags/table2_group*) is skipped",
    )
    p.add_argument(
        "--method",
        choices=("filter", "output-error", "filter-error"),
        default="filter",
        help="output-error or filter-error: fit each bag by that method as identify does, into OUT/identify.csv "
        "(identify's columns; no plots, no estimates bags); exit 1 if a fit failed, did not "
        "converge or is no good fit",
    )
    add_cluster_arguments(p)
    p.set_defaults(func=cmd_batch)
    p = sub.add_parser(
        "plot",
        help="overlay estimates.csv files (e.g. both models): the paper's Figs. 4-5",
        description="Overlay the estimate histories of estimates.csv files (as estimate --out "
        "writes them), e.g. the ratio model's and the K-model's of one bag, as the "
        "paper sets them side by side (Figs. 4 and 5): Cm_alpha and Cl, estimate with "
        "1 sigma, the settled part zoomed, eps and sigma, each Tf marked.",
    )
    p.add_argument("csv", nargs="+", help="estimates.csv files, one line style each")
    p.add_argument("--out", required=True, help="PNG of the overlaid Cm_alpha and Cl histories")
    p.add_argument(
        "--parameters",
        metavar="PNG",
        help="also a PNG of every estimated parameter (band, truth, not identified / held spans) "
        "and each file's correlation matrix at its last estimate",
    )
    p.add_argument(
        "--label", action="append", help="name of each CSV in the legends, in order (default: its folder's name)"
    )
    p.add_argument(
        "--truth",
        action="store_true",
        help="draw the truth of the case: config/table1.yaml under --params-file's files",
    )
    add_params_file(p, CASE_FILES)
    p.add_argument("--run", type=int, default=1, help="which run of each CSV (after a reset: 2, 3 ...)")
    p.set_defaults(func=cmd_plot)
    p = sub.add_parser(
        "identify",
        help="post-flight output-error fit of each bag, beside the filter and smoother",
        description="Fit each bag's record by output error (maximum likelihood: the filter's "
        "flight-form model integrated from its estimated initial state with no process "
        "noise, R estimated from the residuals, Gauss-Newton), beside the filter's final "
        "estimate and the smoother's: identify.csv (per run: each parameter with its "
        "Cramer-Rao bound, raw and corrected for coloured residuals, the filter's and "
        "smoother's estimates, residual RMS and R^2 per output, iterations, cost), "
        "BAG_fit.png (each output measured and modelled, the residuals below) and a "
        "printed comparison. A fit whose residuals exceed the measurement noise the "
        "filter assumes (estimator.measurement_sigma or the messages' covariances) is "
        "no good fit: its outputs are named (column unexplained). Exit code 0 when "
        "every fit converged and explains its outputs; 1 when one did not, or a bag "
        "could not be fitted (said why, its row written); 2 for a usage or parameter "
        "error.",
    )
    p.add_argument("bag", nargs="+", help="bags: .mcap files, bag folders, or folders of split .mcap files")
    p.add_argument("--out", required=True, help="directory for identify.csv and the fit plots")
    add_estimator_arguments(p, remap=True)
    p.add_argument(
        "--salvage",
        action="store_true",
        help="fit what a damaged bag still holds, warning what was lost (default: refuse it)",
    )
    p.add_argument(
        "--method",
        choices=("output-error", "filter-error"),
        default="output-error",
        help="filter-error: fit the filter's innovations (process noise in the model, for flights the "
        "deterministic model cannot follow), the fit plot showing them; output error is fitted beside "
        "it for the table and identify.csv (a row per method), the exit code judging filter error",
    )
    p.set_defaults(func=cmd_identify)
    p = sub.add_parser("watch", help="print a running estimator's estimates and health (needs ROS)")
    p.add_argument("--namespace", default="", help="the estimator's namespace, e.g. ratio")
    p.add_argument(
        "--period",
        type=float,
        default=0.1,
        help="s of data time between estimate lines (the last before the data end always shown)",
    )
    p.add_argument("--count", type=int, help="exit after this many lines (default: until Ctrl-C)")
    p.add_argument("--timeout", type=float, help="exit (code 1) after this many s without a line")
    p.set_defaults(func=cmd_watch)
    return parser


def main(argv=None):
    """The command's exit code; as the command, SIGINT / SIGTERM at any moment end it with one
    line (``reentry-estimator: interrupted``, ``watch: ...`` for watch) and 130 / 143, once what
    it started is shut down (Dask workers, the embedded cluster) and its partial outputs removed."""
    global _starting
    name = "reentry-estimator"
    try:
        args = build_parser().parse_args(argv)
        name = "watch" if args.command == "watch" else name
        if _starting is not None:
            starting, _starting = _starting, None
            starting.__exit__(None, None, None)  # a signal during the imports is raised here
        return _command(args)
    except Exception as error:  # an error the signal caused on the way out is the signal's
        cause = interrupted_by(error)
        if cause is None or not AS_COMMAND:
            raise
        hold_signals()
        return interrupted(name, interruption(cause))
    except KeyboardInterrupt as error:
        if not AS_COMMAND:
            raise
        hold_signals()
        return interrupted(name, interruption(error))


def _command(args):
    if hasattr(args, "params_file"):
        args.params_file = params_layers(args)
    try:
        return args.func(args)
    except (*FAILURES, OSError, fleet.FleetError) as error:  # what the data, a file or the cluster refuses
        if (cause := interrupted_by(error)) is not None:
            raise cause from None
        print(f"reentry-estimator: error: {fleet.described(error)}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
