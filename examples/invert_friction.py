"""Recover E and Mindlin friction mu together from P pulses measured on other packings.

One P speed does not identify mu (docs/validation.md): d ln v / d ln mu is
about 0.09, and the packing scatter of a speed swamps it. The rotational
share of the bed's kinetic energy moves about six times as much with mu and
hardly with E, while the speed moves mostly with E, so the two together pin
both. This script:

1. measures, on every packing of ``--targets`` and ``--fit`` (the top
   ``--depth`` m of members of a shipped ensemble) at the true material (the
   shipped LL chondrite, E = 2.1e10 Pa, with friction ``--friction``), each
   ``--observables`` entry and its slopes d obs / d ln E and d obs / d ln mu
   by forward mode (:func:`jaxwave.sensitivity.sensitivity`);
2. scores every split of those packings into as many targets and fit members
   to first order (``inverse.coverage`` with the slopes): the share whose
   95 % Student-t intervals would hold the truth;
3. makes targets of the ``--targets`` packings' means, with their standard
   errors, and inverts (E, mu) on the ``--fit`` packings from E = 1e10 Pa
   (half the truth) and the shipped mu = 0.5 (``inverse.invert_material``),
   printing the 95 % intervals;
4. recomputes the uncertainty at the same end point from central
   differences of forward runs (``slopes=--secant-step``): forward mode
   overstates the share's slope in mu where contacts start or stop
   slipping (docs/validation.md), which would make the interval too narrow.

Speeds are timed as the E inversion's are: the rise through half each bin's
peak energy over exactly ``--bins`` at every material (``rise-fixed``), so
``speed_bed`` is the speed fitted over those bins.

    python examples/invert_friction.py --friction 0.3 [--ensemble seed-1000Pa] [--targets 0,1,2,3]
        [--fit 4,5,6,7] [--depth 0.3] [--amplitudes 1e-3] [--observables speed_bed,rotational_share]
        [--json FILE]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time

import numpy as np

import jaxwave as jw
from inverse import coverage, invert_material
from jaxwave.column import top_of
from jaxwave.ensemble import mean_and_error
from jaxwave.sensitivity import OBSERVABLES, sensitivity

PARAMS = ("youngs_modulus", "friction")


def measured(members, truth, amplitudes, names, options) -> tuple[np.ndarray, np.ndarray]:
    """(values (n_members, k), slopes (n_members, k, 2)): the ``names``
    observables of each amplitude's P pulse on each member at ``truth``, and
    their d / d (ln E, ln mu), by forward mode."""
    values, slopes = [], []
    for n, member in enumerate(members):
        row, slope = [], []
        for a in amplitudes:
            found = sensitivity(member, "P", a, material=truth, **options)
            row += [found[name][0] for name in names]
            slope += [(found[name][2], found[name][1]) for name in names]
        values.append(row)
        slopes.append(slope)
        print(f"  member {n}: " + ", ".join(f"{v:.5g}" for v in row), flush=True)
    return np.array(values), np.array(slopes)


def scored(values, slopes, n_targets: int, n_fit: int) -> dict:
    """First-order coverage of every split (``inverse.coverage``), with the members' mean slopes."""
    result = coverage(values, n_targets, n_fit, slopes=np.mean(slopes, axis=0))
    within = {level: result.within_interval(level) for level in (0.683, 0.95)}
    sigmas, dofs = result.of(tuple(range(n_targets)), tuple(range(n_targets, n_targets + n_fit)))
    for k, name in enumerate(PARAMS):
        print(f"coverage of {name}, {len(result.splits)} splits: {100 * within[0.683][k]:.0f} % and "
              f"{100 * within[0.95][k]:.0f} % within their 68.3 % and 95 % t intervals; the listed split "
              f"{sigmas[k]:.2f} sigma at {dofs[k]:.1f} dof")
    return {"n_splits": len(result.splits), "within_t68": within[0.683].tolist(),
            "within_t95": within[0.95].tolist(), "split_sigmas": sigmas.tolist(), "split_dofs": dofs.tolist()}


def targets_of(values, amplitudes, names) -> list[dict]:
    """One target per amplitude: each observable's mean over the target packings, its standard error and n."""
    targets = []
    for i, a in enumerate(amplitudes):
        observed = {}
        for j, name in enumerate(names):
            mean, error, n = mean_and_error(values[:, i * len(names) + j])
            observed[name] = (mean, error, n)
        targets.append(dict(kind="P", amplitude=a, observables=observed))
        print(f"  target {a * 1e3:g} mm: " + ", ".join(f"{k} {m:.5g} +- {e:.2g}" for k, (m, e, _) in
                                                        observed.items()))
    return targets


def recovered(fit_members, targets, truth, start, bins, options, steps, secant_step) -> dict:
    """(E, mu) inverted on ``fit_members`` from ``start`` {parameter: value}; the truth's place in each
    95 % interval, with the uncertainty from forward-mode slopes and, at the same end point, from
    central differences of forward runs with ``secant_step`` in ln E and ln mu (0: not computed)."""
    initial = dataclasses.replace(truth, **start)
    result = invert_material(fit_members, targets, PARAMS, initial, bins=bins, steps=steps, **options)
    print(f"{len(result.history)} steps, {result.evaluations} evaluations, {result.seconds:.0f} s")
    out = {"forward": placed(result, truth), "inversion": result.to_dict()}
    if secant_step:
        secant = invert_material(fit_members, targets, PARAMS, result.material, bins=bins, steps=0,
                                 slopes=secant_step, **options)
        print(f"the same end point, slopes by central differences (h = {secant_step:g} in ln E, ln mu):")
        out["secant"] = placed(secant, truth)
        out["secant_inversion"] = secant.to_dict()
    return out


def placed(result, truth) -> dict:
    """Each parameter's value, sigma, dof and 95 % interval, and where the truth falls."""
    out = {}
    for name in PARAMS:
        value, std, dof = result.values[name], result.std[name], result.dof[name]
        low, high = result.interval(0.95)[name]
        true = getattr(truth, name)
        factor = math.sqrt(high / low)
        print(f"recovered {name} = {value:.4g} +- {std:.2g} (1 sigma, {dof:.1f} dof); 95 % interval "
              f"{low:.4g} .. {high:.4g} (a factor {factor:.2f} either side): the truth {true:g} is "
              f"{abs(value - true) / std:.2f} sigma away, {'inside' if low <= true <= high else 'outside'}")
        out[name] = {"value": value, "std": std, "dof": dof, "interval_95": [low, high], "truth": true,
                     "factor": factor, "inside_95": bool(low <= true <= high)}
    return out


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--friction", type=float, default=0.3, help="the true mu")
    parser.add_argument("--ensemble", default="seed-1000Pa")
    parser.add_argument("--targets", default="0,1,2,3", help="members that make the targets")
    parser.add_argument("--fit", default="4,5,6,7", help="members inverted on")
    parser.add_argument("--depth", type=float, default=0.3, help="m of each column kept")
    parser.add_argument("--amplitudes", default="1e-3", help="m, comma-separated (P pulses)")
    parser.add_argument("--observables", default="speed_bed,rotational_share",
                        help=f"comma-separated, of {', '.join(OBSERVABLES)}")
    parser.add_argument("--duration", type=float, default=1e-3, help="s")
    parser.add_argument("--n-bins", type=int, default=10)
    parser.add_argument("--bins", default="4,5,6,7,8", help="bins the speed is fitted over")
    parser.add_argument("--start-e", type=float, default=1e10, help="E to start from, Pa")
    parser.add_argument("--start-friction", type=float, default=0.5, help="mu to start from")
    parser.add_argument("--steps", type=int, default=15)
    parser.add_argument("--secant-step", type=float, default=0.05,
                        help="central-difference step in ln E and ln mu for the second uncertainty (0: none)")
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    start = time.perf_counter()
    sets = [[int(k) for k in text.split(",")] for text in (args.targets, args.fit)]
    if set(sets[0]) & set(sets[1]):
        parser.error("--targets and --fit must be different packings")
    names = args.observables.split(",")
    amplitudes = [float(a) for a in args.amplitudes.split(",")]
    bins = tuple(int(k) for k in args.bins.split(","))
    members = jw.load_ensemble(args.ensemble)
    members = [top_of(members[k], args.depth) for k in sets[0] + sets[1]]
    truth = dataclasses.replace(members[0].material, friction=args.friction)
    options = dict(duration=args.duration, n_bins=args.n_bins, arrival="rise-fixed")
    print(f"observables at the truth (E = {truth.youngs_modulus:g} Pa, mu = {args.friction:g}):")
    values, slopes = measured(members, truth, amplitudes, names, dict(options, fixed_bins=bins))
    report = {"settings": vars(args), "values": values.tolist(), "slopes": slopes.tolist(),
              "coverage": scored(values, slopes, len(sets[0]), len(sets[1]))}
    targets = targets_of(values[:len(sets[0])], amplitudes, names)
    start_at = {"youngs_modulus": args.start_e, "friction": args.start_friction}
    report.update(recovered(members[len(sets[0]):], targets, truth, start_at, bins, options, args.steps,
                            args.secant_step))
    report["seconds"] = time.perf_counter() - start
    print(f"\nTotal {report['seconds']:.0f} s")
    if args.json:
        with open(args.json, "w") as out:
            json.dump(report, out, indent=2)


if __name__ == "__main__":
    main()
