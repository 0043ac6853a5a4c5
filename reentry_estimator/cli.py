"""``reentry-estimator``: the offline command line (no ROS graph needed).

``paper`` runs the paper's Table 2 and Table 3 experiments and the 1976-atmosphere check,
prints them beside the paper's numbers, and with ``--out DIR`` writes CSV files.
"""

import argparse
import csv
import sys
from pathlib import Path

from .core import paper
from .core.params import ParameterError
from .share import config_dir


def write_csv(path, columns, rows):
    with open(path, "w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(columns)
        writer.writerows(["" if v is None else v for v in row] for row in rows)


def cmd_paper(args):
    case, cfg, (groups, cn_alphas) = paper.load(args.case, args.estimator, args.experiments)
    out = Path(args.out) if args.out else None
    if out:
        out.mkdir(parents=True, exist_ok=True)      # fail before the work, not after it
    truth_cma = case.aero.cm_alpha
    table2 = paper.run_table2(case, cfg, groups)
    print(paper.format_table2(groups, table2, truth_cma), end="\n\n")
    table3 = paper.run_table3(case, cfg, cn_alphas)
    print(paper.format_table3(table3), end="\n\n")
    print(paper.format_atmosphere(paper.run_atmosphere_check(case, cfg), truth_cma))
    if out:
        write_csv(out / "table2.csv", paper.TABLE2_COLUMNS, paper.table2_rows(groups, table2, truth_cma))
        write_csv(out / "table3.csv", paper.TABLE3_COLUMNS, paper.table3_rows(table3))
        print(f"\nwrote {out / 'table2.csv'} and {out / 'table3.csv'}")
    return 0


def build_parser():
    cfg = config_dir()
    parser = argparse.ArgumentParser(prog="reentry-estimator", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("paper", help="reproduce the paper's Tables 2 and 3")
    p.add_argument("--case", default=str(cfg / "table1.yaml"), help="truth case params file")
    p.add_argument("--estimator", default=str(cfg / "estimator.yaml"), help="estimator params file")
    p.add_argument("--experiments", default=str(cfg / "paper.yaml"), help="Table 2/3 params file")
    p.add_argument("--out", help="directory for table2.csv and table3.csv")
    p.set_defaults(func=cmd_paper)
    return parser


def main(argv=None):
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ParameterError, ValueError, FloatingPointError, OSError) as error:
        print(f"reentry-estimator: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
