"""How many packings make the gradient follow the trend, and which arrival does.

For the first M members of a shipped ensemble (the top ``--depth`` m of
each, lowered onto the wall, or the whole column), the elasticity
d ln v / d ln E of the fitted speed of one P pulse, exactly (``jax.grad`` of
the ensemble mean, :func:`jaxwave.differentiable.wave_speed_fn`) and by a
central difference of step ``--step`` (1e-2: the large step that sees the
trend, not the wiggles), for each member alone and for M = 2 ... all;
once per arrival definition (``--arrivals``: the soft peak, the rise
through half the bin's peak energy, and that rise over the bins the forward
run reached).

    python examples/ensemble_gradient.py [--ensemble seed-1000Pa] [--members 4] [--depth 0.25] [--amplitude 1e-3]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import jax
import numpy as np

import jaxwave as jw
from jaxwave.column import top_of
from jaxwave.differentiable import wave_speed_fn


def member_values(f, material, step: float) -> np.ndarray:
    """(v, dv/dE exact, v at E (1 + step), v at E (1 - step)) of one member's speed ``f``."""
    e = material.youngs_modulus
    return np.array([float(f(material)), float(jax.grad(f)(material).youngs_modulus),
                     float(f(dataclasses.replace(material, youngs_modulus=e * (1 + step)))),
                     float(f(dataclasses.replace(material, youngs_modulus=e * (1 - step))))])


def elasticities(values: np.ndarray, e: float, step: float) -> tuple[float, float]:
    """(exact, central-difference) d ln v / d ln E of the mean speed of the members' ``values`` (M, 4)."""
    v, dv, up, down = values.mean(0)
    return dv * e / v, (up - down) / (2 * step * v)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--ensemble", default="seed-1000Pa")
    parser.add_argument("--members", type=int, default=4, help="the first M members of the ensemble")
    parser.add_argument("--depth", type=float, default=0.25, help="m of each column kept (0: all)")
    parser.add_argument("--amplitude", type=float, default=1e-3, help="m")
    parser.add_argument("--duration", type=float, default=6e-4, help="s")
    parser.add_argument("--n-bins", type=int, default=10)
    parser.add_argument("--step", type=float, default=1e-2)
    parser.add_argument("--arrivals", default="soft,rise,rise-fixed", help="arrival definitions, comma-separated")
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    start = time.perf_counter()
    members = [top_of(c, args.depth) if args.depth else c for c in jw.load_ensemble(args.ensemble, args.members)]
    material = members[0].material
    rows = []
    for arrival in args.arrivals.split(","):
        options = dict(duration=args.duration, n_bins=args.n_bins, bins="fit", arrival=arrival)
        values = np.array([member_values(wave_speed_fn(m, "P", args.amplitude, **options), material, args.step)
                           for m in members])
        print(f"\n{args.ensemble}, top {args.depth} m, {args.amplitude * 1e3:g} mm P, {arrival} arrivals: "
              f"d ln v / d ln E (central difference at h = {args.step:g})")
        print(f"{'members':>8} {'exact':>8} {'difference':>11} {'exact/diff - 1':>15}")
        for label, group in ([(f"#{k}", [k]) for k in range(len(members))]
                             + [(f"0..{m - 1}", list(range(m))) for m in range(2, len(members) + 1)]):
            exact, difference = elasticities(values[group], material.youngs_modulus, args.step)
            rows.append(dict(arrival=arrival, members=label, n=len(group), exact=exact, difference=difference,
                             mismatch=exact / difference - 1))
            print(f"{label:>8} {exact:8.4f} {difference:11.4f} {exact / difference - 1:15.3f}", flush=True)
    seconds = time.perf_counter() - start
    print(f"{seconds:.0f} s")
    if args.json:
        with open(args.json, "w") as out:
            json.dump(dict(vars(args), rows=rows, seconds=seconds), out, indent=2)


if __name__ == "__main__":
    main()
