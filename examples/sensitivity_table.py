"""The sensitivity table of docs/validation.md over a design of pulses: for
each (pressure, kind, amplitude), each observable of
``jaxwave.sensitivity.OBSERVABLES``, its derivatives in ln mu and ln E by
forward mode and by central differences of forward runs (``--secant-step``)
on packing #0, its packing-to-packing sd over the first ``--members``
packings, and the packings needed for +-20 % on mu (from the central
difference).

    python examples/sensitivity_table.py --columns seed-1000Pa --members 3 --depth 0.3 \
        --kinds P,S --amplitudes 1e-4,1e-3,5e-3 --duration 1.5e-3 [--csv rows.csv] [--out table.md]

``--depth`` (m) runs on the top of each packing lowered onto the wall
(:func:`jaxwave.column.top_of`), a small scale; leave it out for the whole
bed. ``--csv`` is rewritten, in one step, with every pulse it holds as each
new pulse finishes, and a rerun skips the pulses it holds (adding the central
differences to those that lack them).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from pathlib import Path

import jaxwave as jw
from jaxwave import tables
from jaxwave.column import top_of
from jaxwave.sensitivity import central_differences, sensitivity, sensitivity_markdown, sensitivity_rows, spread

FIELDS = ("pulse", "observable", "value", "d_ln_mu", "d_ln_e", "d_ln_mu_cd", "d_ln_e_cd", "sd", "packings",
          "tolerance")


def pulse_rows(columns, kind, amplitude, label, args, held=None) -> list[dict]:
    """The table rows of one pulse on the packings ``columns``; ``held``: its
    rows read back from the CSV, whose forward-mode slopes and sd are kept."""
    material = dataclasses.replace(columns[0].material, friction=args.friction)
    options = dict(duration=args.duration, n_bins=args.n_bins, top=args.top)
    if held is None:
        derivatives = sensitivity(columns[0], kind, amplitude, material=material, **options)
        spreads = spread(columns, kind, amplitude, material=material, **options)
    else:
        derivatives = {r["observable"]: (r["value"], r["d_ln_mu"], r["d_ln_e"]) for r in held}
        spreads = {r["observable"]: (math.nan, r["sd"]) for r in held}
    differences = (central_differences(columns[0], kind, amplitude, material=material, step=args.secant_step,
                                       **options) if args.secant_step > 0 else None)
    return sensitivity_rows(label, derivatives, spreads, differences=differences)


def has_differences(rows) -> bool:
    """Whether the rows of one pulse read back hold central differences."""
    values = (r.get("d_ln_mu_cd") for r in rows)
    return any(v not in (None, "") and math.isfinite(float(v)) for v in values)


def done_labels(path: Path | None) -> dict:
    """{pulse label: its rows} already in the CSV at ``path``."""
    rows = {}
    for row in tables.read_table(path) if path is not None and path.exists() else []:
        rows.setdefault(row["pulse"], []).append(row)
    return rows


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--columns", default="seed-1000Pa", help="shipped ensembles' names, comma-separated")
    parser.add_argument("--members", type=int, default=3, help="packings for the sd (>= 2)")
    parser.add_argument("--depth", type=float, default=None, help="m: the top of each packing only")
    parser.add_argument("--kinds", default="P", help="comma-separated")
    parser.add_argument("--amplitudes", default="1e-3", help="m, comma-separated")
    parser.add_argument("--duration", type=float, default=1.5e-3, help="s")
    parser.add_argument("--n-bins", type=int, default=10)
    parser.add_argument("--friction", type=float, default=0.5)
    parser.add_argument("--top", type=float, default=0.3, help="m: the top section of speed_top")
    parser.add_argument("--secant-step", type=float, default=0.05,
                        help="central differences at mu e^(+-h) and E e^(+-h); 0: forward mode only")
    parser.add_argument("--csv", type=Path, default=None, help="rows, rewritten as each pulse finishes (resumes)")
    parser.add_argument("--out", type=Path, default=None, help="write the Markdown table here")
    args = parser.parse_args()
    done = done_labels(args.csv)
    table = []
    for name in args.columns.split(","):
        columns = jw.load_ensemble(name, args.members)
        if args.depth is not None:
            columns = [top_of(c, args.depth) for c in columns]
        for kind in args.kinds.split(","):
            for amplitude in (float(a) for a in args.amplitudes.split(",")):
                where = f"top {args.depth:g} m of " if args.depth is not None else ""
                label = f"{kind} {amplitude * 1e3:g} mm, {where}{name}"
                held = done.get(label)
                fresh = held is None or (args.secant_step > 0 and not has_differences(held))
                rows = pulse_rows(columns, kind, amplitude, label, args, held) if fresh else held
                table += rows
                if args.csv is not None and fresh:
                    done[label] = rows          # the file keeps every pulse it held, and gains this one
                    tables.write_rows(args.csv, [r for kept in done.values() for r in kept], FIELDS)
                print(sensitivity_markdown(rows), flush=True)
    if args.out:
        args.out.write_text(sensitivity_markdown(table))


if __name__ == "__main__":
    main()
