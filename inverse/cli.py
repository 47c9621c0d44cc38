"""``jaxwave invert``: material parameters from measured wave speeds. Registered
with the ``jaxwave`` command through the ``jaxwave.commands`` entry point."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

from jaxwave.cli import positive
from jaxwave.io import load_column

from .inversion import invert_material, parameter_name, read_targets


def add_invert_command(sub):
    """Add ``invert`` to the ``jaxwave`` subparsers ``sub``."""
    inv = sub.add_parser("invert", help="recover material parameters from measured wave speeds")
    inv.add_argument("targets", help="CSV: column, kind, amplitude, wave_speed and/or arrival_times (a sweep table)")
    inv.add_argument("--params", default="E", help="comma-separated: E, nu, rho, mu, e (or Material field names)")
    inv.add_argument("--column", default=None, help="column of targets without one (shipped name or file)")
    inv.add_argument("--initial", default=None, help="start values, e.g. E=5e9,mu=0.3 (default: the column's)")
    inv.add_argument("--bins", default="16,7",
                     help="the speed's bins (two: between them; more: a fit over them), or 'fit'")
    inv.add_argument("--steps", type=positive(int), default=30)
    inv.add_argument("--noise", type=positive(float), default=None, help="relative 1-sigma of the targets")
    inv.add_argument("--duration", type=positive(float), default=4e-3, help="s")
    inv.add_argument("--dt", type=positive(float), default=1e-6, help="s")
    inv.add_argument("--n-bins", type=positive(int), default=25)
    inv.add_argument("--json", default=None, help="write the result as JSON to FILE, or '-' for stdout")
    inv.set_defaults(handler=invert_command)


def _initial_material(column: str, overrides: str | None):
    """The column's material with ``overrides`` ("E=5e9,mu=0.3") applied."""
    initial = load_column(column).material
    for item in overrides.split(",") if overrides else []:
        name, _, value = item.partition("=")
        initial = dataclasses.replace(initial, **{parameter_name(name.strip()): float(value)})
    return initial


def invert_command(args):
    """Run ``jaxwave invert`` on parsed ``args``; print or write the result."""
    targets = read_targets(args.targets, args.column)
    column = args.column or targets[0].column
    bins = "fit" if args.bins == "fit" else tuple(int(b) for b in args.bins.split(","))
    if bins != "fit" and (len(bins) < 2 or not all(1 <= b <= args.n_bins for b in bins)):
        raise ValueError(f"bins must be two or more bin numbers in 1..{args.n_bins} (--n-bins) or 'fit', "
                         f"got {args.bins}")
    result = invert_material(column, targets, tuple(args.params.split(",")), _initial_material(column, args.initial),
                             steps=args.steps, bins=bins, noise=args.noise, progress=args.json != "-",
                             duration=args.duration, dt=args.dt, n_bins=args.n_bins)
    text = json.dumps(result.to_dict(), indent=2)
    if args.json == "-":
        print(text)
        return
    if args.json:
        Path(args.json).write_text(text + "\n")
    intervals = result.interval(0.95)
    for name, value in result.values.items():
        print(f"{name} = {value:.6g} (+- {100 * result.std_per_percent[name]:.3g} % per 1 % target noise"
              + (f"; +- {result.std[name]:.3g} at the given noise, {result.dof[name]:.3g} degrees of freedom, "
                 "95 % interval {:.6g} .. {:.6g}".format(*intervals[name]) if math.isfinite(result.std[name])
                 else "") + ")")
    print(f"{'converged' if result.converged else 'not converged'} after {len(result.history)} steps, "
          f"{result.evaluations} evaluations, {result.seconds:.0f} s")
