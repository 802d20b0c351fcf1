#!/usr/bin/env python3
"""One row of several `duethoi eval --json` reports side by side, as a Markdown table: how
docs/results.md sets models, ablations, baselines and samplers next to each other.

    python3 tools/results_table.py --row all full=eval-full.json flattened=eval-flat.json ...
    python3 tools/results_table.py --row Bim.-Art. --truth shipped=eval.json   # the truth's row too

Each argument is NAME=FILE (the table's first column, then the report). The columns are the
paper's metrics in the order `duethoi eval` prints them, then MDev; `-` where a metric has no
value. `--seconds NAME=S` adds a seconds-per-sequence column for the rows named.
"""
from __future__ import annotations

import argparse
import json
import sys

# (heading, JSON field, format)
COLUMNS = [
    ("prompts", "prompts", "{:d}"),
    ("samples", "samples", "{:d}"),
    ("Phy↑", "phy", "{:.3f}"),
    ("C-F1↑", "c_f1", "{:.3f}"),
    ("MPJPE_A↓ mm", "mpjpe_a_mm", "{:.1f}"),
    ("OTE↓ cm", "ote_cm", "{:.2f}"),
    ("ORE↓ °", "ore_deg", "{:.2f}"),
    ("SD↑ cm", "sd_cm", "{:.2f}"),
    ("OD↑ cm", "od_cm", "{:.2f}"),
    ("C-Rate↑", "c_rate", "{:.3f}"),
    ("C-Stab↑", "c_stab", "{:.3f}"),
    ("NN-Rel↓ m", "nn_rel_m", "{:.3f}"),
    ("AE↓ °", "articulation_error_deg", "{:.2f}"),
    ("PD↓ mm", "penetration_depth_mm", "{:.2f}"),
    ("PV↓ cm³", "penetration_volume_cm3", "{:.2f}"),
    ("MDev↓ mm", "mdev_mm", "{:.2f}"),
]


def cell(metrics: dict, field: str, fmt: str) -> str:
    value = metrics.get(field)
    return "-" if value is None else fmt.format(value)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("reports", nargs="+", metavar="NAME=FILE")
    p.add_argument("--row", default="all", help="the report row to set side by side (default: all)")
    p.add_argument("--truth", action="store_true", help="also give the first report's ground-truth row")
    p.add_argument("--seconds", action="append", default=[], metavar="NAME=S",
                   help="seconds per sequence of the row NAME (a column of its own)")
    args = p.parse_args(argv)
    seconds = dict(s.split("=", 1) for s in args.seconds)
    rows = []
    for item in args.reports:
        name, sep, path = item.partition("=")
        if not sep:
            p.error(f"{item!r}: expected NAME=FILE")
        with open(path) as f:
            report = json.load(f)
        found = [r for r in report["rows"] if r["name"] == args.row]
        if not found:
            p.error(f"{path}: no row {args.row!r} (rows: {[r['name'] for r in report['rows']]})")
        rows.append((name, found[0]["metrics"]))
        if args.truth and len(rows) == 1:
            truth = ("ground truth", found[0]["truth_metrics"])
    if args.truth:
        rows.append(truth)
    head = ["", *[c[0] for c in COLUMNS]] + (["s/seq"] if seconds else [])
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, metrics in rows:
        cells = [name, *[cell(metrics, field, fmt) for _, field, fmt in COLUMNS]]
        if seconds:
            cells.append(seconds.get(name, "-"))
        out.append("| " + " | ".join(cells) + " |")
    print("\n".join(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
