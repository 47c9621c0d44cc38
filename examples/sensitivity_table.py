"""The sensitivity table of docs/validation.md for one pulse: each
observable of ``jaxwave.sensitivity.OBSERVABLES``, its derivatives in ln mu
and ln E by forward mode on packing #0, its packing-to-packing sd over the
first ``--members`` packings, and the packings needed for +-20 % on mu.

    python examples/sensitivity_table.py --column seed-1000Pa --members 3 --depth 0.25 \
        --kind P --amplitude 1e-3 --duration 1.5e-3 [--out table.md]

``--depth`` (m) runs on the top of each packing lowered onto the wall
(:func:`jaxwave.column.top_of`), a small scale; leave it out for the whole bed.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import jaxwave as jw
from jaxwave.column import top_of
from jaxwave.sensitivity import sensitivity, sensitivity_markdown, sensitivity_rows, spread


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--column", default="seed-1000Pa", help="a shipped ensemble's name")
    parser.add_argument("--members", type=int, default=3, help="packings for the sd (>= 2)")
    parser.add_argument("--depth", type=float, default=None, help="m: the top of each packing only")
    parser.add_argument("--kind", choices=("P", "S"), default="P")
    parser.add_argument("--amplitude", type=float, default=1e-3, help="m")
    parser.add_argument("--duration", type=float, default=1.5e-3, help="s")
    parser.add_argument("--n-bins", type=int, default=10)
    parser.add_argument("--friction", type=float, default=0.5)
    parser.add_argument("--top", type=float, default=0.3, help="m: the top section of speed_top")
    parser.add_argument("--out", type=Path, default=None, help="write the Markdown table here")
    args = parser.parse_args()
    columns = jw.load_ensemble(args.column, args.members)
    if args.depth is not None:
        columns = [top_of(c, args.depth) for c in columns]
    material = dataclasses.replace(columns[0].material, friction=args.friction)
    options = dict(duration=args.duration, n_bins=args.n_bins)
    derivatives = sensitivity(columns[0], args.kind, args.amplitude, material=material, top=args.top, **options)
    spreads = spread(columns, args.kind, args.amplitude, material=material, top=args.top, **options)
    where = f"top {args.depth:g} m of " if args.depth is not None else ""
    label = f"{args.kind} {args.amplitude * 1e3:g} mm, {where}{args.column}"
    table = sensitivity_markdown(sensitivity_rows(label, derivatives, spreads))
    print(table)
    if args.out:
        args.out.write_text(table)


if __name__ == "__main__":
    main()
