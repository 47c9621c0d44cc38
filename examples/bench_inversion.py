"""Friction alone, E known, read back from one pulse's rotational share: by
the gradient path and by a scan of forward runs, timed side by side.

seed-1000Pa, a damped (viscoelastic, c = 3e6 1/(m s)) Mindlin 1 mm P pulse
of ``--duration`` (4 ms), f64. The target is the rotational share of the
bed's kinetic energy of a forward run at ``--truth`` (mu = 0.45). Then:

- ``invert_material`` fits mu alone from ``--start`` (0.5), E known, by
  Levenberg-Marquardt on the residual, its slope by forward mode (the
  compiled kernel's tangent call), then by central differences of forward
  runs over ``--secant-step`` in ln mu (``fit_slopes``: the share moves in
  small steps as contacts start or stop slipping);
- a scan runs ``jw.pulse`` at ``--grid`` mu values, then regula falsi in
  ln mu inside the pair that brackets the target, until mu moves by less
  than the better gradient path's error (the same precision), at most
  ``--most`` runs.

Each prints its mu, its error against the truth and its wall time, compile
included (each path compiles once).

    python examples/bench_inversion.py [--duration 4e-3] [--truth 0.45] [--grid 0.3,0.4,0.5,0.6]
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

import jaxwave as jw
from inverse import invert_material
from jaxwave.sensitivity import OBSERVABLES, observables_of

DAMPING = 3e6
SHARE = OBSERVABLES.index("rotational_share")


def share_of(column, material, duration: float) -> float:
    """The rotational share of one forward run (the soft arrivals)."""
    res = jw.pulse(column, "P", 1e-3, duration=duration, material=material, progress=False)
    return float(np.asarray(observables_of(res.bins, res.arrival_times("soft"), res.bed_height))[SHARE])


def scan(column, material, grid, target: float, duration: float, tolerance: float, most: int) -> tuple:
    """(mu, runs): mu read back from forward runs: the share on ``grid``,
    then regula falsi in ln mu inside the bracketing pair until mu moves by
    less than ``tolerance`` (at most ``most`` runs in all)."""
    def share(log_mu):
        return share_of(column, dataclasses.replace(material, friction=float(np.exp(log_mu))), duration) - target

    points = [(float(np.log(mu)), share(np.log(mu))) for mu in grid]
    pairs = [(a, b) for a, b in zip(points, points[1:]) if a[1] * b[1] <= 0]
    if not pairs:
        raise ValueError(f"the target share {target} lies outside the grid's shares {[p[1] + target for p in points]}")
    (low, high), mu = pairs[0], np.nan
    while len(points) < most:
        guess = low[0] - low[1] * (high[0] - low[0]) / (high[1] - low[1])
        if abs(np.exp(guess) - mu) < tolerance:
            break
        mu, new = float(np.exp(guess)), (guess, share(guess))
        points.append(new)
        low, high = (new, high) if new[1] * low[1] > 0 else (low, new)
    return mu, len(points)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--column", default="seed-1000Pa")
    parser.add_argument("--duration", type=float, default=4e-3, help="s")
    parser.add_argument("--truth", type=float, default=0.45)
    parser.add_argument("--start", type=float, default=0.5)
    parser.add_argument("--grid", default="0.3,0.4,0.5,0.6")
    parser.add_argument("--steps", type=int, default=8)
    parser.add_argument("--most", type=int, default=10, help="forward runs the scan may take")
    parser.add_argument("--secant-step", type=float, default=0.05, help="central-difference step in ln mu")
    args = parser.parse_args()
    column = jw.load_column(args.column)
    m = column.material
    material = jw.Material(m.youngs_modulus, m.poisson_ratio, m.density, friction=args.start,
                           damping="viscoelastic", damping_coefficient=DAMPING)
    target = share_of(column, dataclasses.replace(material, friction=args.truth), args.duration)
    print(f"{args.column}, {args.duration * 1e3:g} ms damped Mindlin 1 mm P pulse; target: the rotational share "
          f"{target:.6f} at mu = {args.truth}\n")
    print("| path | mu | error | wall s |")
    print("|---|---|---|---|")
    errors = []
    for slopes in ("forward", args.secant_step):
        start = time.perf_counter()
        result = invert_material(column, [dict(column=column, kind="P", amplitude=1e-3,
                                               observables={"rotational_share": target})],
                                 params=("friction",), initial=material, steps=args.steps, progress=False,
                                 fit_slopes=slopes, duration=args.duration)
        mu = float(result.material.friction)
        errors.append(abs(mu - args.truth))
        label = "forward mode" if slopes == "forward" else f"central differences, h = {slopes:g}"
        print(f"| invert_material (Levenberg-Marquardt, slopes by {label}), {result.evaluations} evaluations | "
              f"{mu:.5f} | {errors[-1]:.1e} | {time.perf_counter() - start:.1f} |", flush=True)
    grid = [float(x) for x in args.grid.split(",")]
    start = time.perf_counter()
    mu_scan, runs = scan(column, material, grid, target, args.duration, max(min(errors), 1e-5), args.most)
    print(f"| scan of forward runs, {runs} runs | {mu_scan:.5f} | {abs(mu_scan - args.truth):.1e} | "
          f"{time.perf_counter() - start:.1f} |")

if __name__ == "__main__":
    main()
