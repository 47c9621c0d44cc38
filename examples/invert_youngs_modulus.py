"""Recover E, and Mindlin friction mu, from wave speeds measured on other packings.

The targets are the mean speeds, with their standard errors, of P pulses
on one set of packings of a shipped ensemble (``--targets``, members at the
true material: LL chondrite, E = 2.1e10 Pa, and mu = 0.5 for the friction
part). The inversion runs on a different set (``--fit``), starting from
E = ``--start-e`` (default 1e10 Pa, half the truth) and mu = 0.2, with
``inverse.invert_material``: Levenberg-Marquardt through the simulator on the ensemble
mean. Each residual is over the standard
error of the difference (the targets' and the fitted ensemble mean's), so
the reported 1-sigma includes the packing-to-packing scatter of both sets;
with a few packings a side it rests on a few degrees of freedom, and the
95 % interval is the Student-t one at the Welch-Satterthwaite dof
(``InversionResult.interval``). The question is whether the truth lies
within it. Arrivals are the rise
through half each bin's peak energy, over exactly the listed ``--bins`` at
every material (``--arrival rise-fixed``): its derivative follows the trend
of the speed (docs/validation.md), and no bin leaves the measurement where
its peak energy moves to the end of the window.

``--depth`` keeps only the top of each column (lowered onto the wall). The
speed is fitted over the listed ``--bins`` (numbered from 1 at the wall),
the same bins for the targets and at every material tried, so that no bin
enters or leaves the measurement as the material changes; ``--duration``
must let the pulse reach them from the start value too.

    python examples/invert_youngs_modulus.py [--ensemble seed-1000Pa] [--targets 0,1,2,3] [--fit 4,5,6]
        [--depth 0.3] [--amplitudes 1e-3] [--bins 4,5,6,7,8] [--coverage] [--json FILE]

``--coverage`` runs no inversion: it measures the speed at the truth on
every member and scores every split of the ensemble into as many targets
and fit members (``inverse.coverage``), to first order where each
inversion would land, in its own sigmas.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import time

import jaxwave as jw
from inverse import coverage, invert_material
from inverse.coverage import t_interval
from jaxwave.column import top_of
from jaxwave.differentiable import wave_speed_fn
from jaxwave.ensemble import mean_and_error

TRUE = {"youngs_modulus": 2.1e10, "friction": 0.5}
START = {"youngs_modulus": 1e10, "friction": 0.2}


def speeds_on(members, material, amplitude, bins, options) -> list[float]:
    """The fitted speed (m/s) of each member at ``material``, measured as the inversion simulates it."""
    return [float(wave_speed_fn(m, "P", amplitude, bins=bins, material=material, **options)(material))
            for m in members]   # built at ``material``: its model terms (friction) are the program's


def targets_on(members, material, amplitudes, bins, options) -> list[dict]:
    """Mean fitted speed and its standard error over ``members``, of each pulse."""
    targets = []
    for a in amplitudes:
        speeds = speeds_on(members, material, a, bins, options)
        mean, error, _ = mean_and_error(speeds)
        targets.append(dict(kind="P", amplitude=a, wave_speed=mean, wave_speed_error=error, wave_speed_n=len(speeds),
                            members=speeds))
        print(f"  target {a * 1e3:g} mm: v = {mean:.2f} +- {error:.2f} m/s "
              f"(members {', '.join(f'{v:.2f}' for v in speeds)})", flush=True)
    return targets


def coverage_of_splits(members, material, amplitude, bins, options, targets, fit) -> dict:
    """Speeds at the truth on every member, and the first-order sigmas of every
    split into as many targets and fit members as ``targets`` and ``fit``
    (:func:`inverse.coverage`)."""
    speeds = speeds_on(members, material, amplitude, bins, options)
    result = coverage(speeds, len(targets), len(fit))
    mean, spread = statistics.mean(speeds), statistics.stdev(speeds)
    print(f"speeds at the truth: {', '.join(f'{v:.1f}' for v in speeds)} m/s; mean {mean:.1f}, "
          f"sd {spread:.1f} ({100 * spread / mean:.2f} %)")
    sigmas, dof = result.of(targets, fit)
    print(f"{len(result.splits)} splits into {len(targets)} targets and {len(fit)} fit members: "
          f"{100 * result.within(1):.0f} % within 1 sigma, {100 * result.within(2):.0f} % within 2 sigma "
          f"(normal law: 68 %, 95 %); {100 * result.within_interval(0.683):.0f} % and "
          f"{100 * result.within_interval(0.95):.0f} % within their 68.3 % and 95 % Student-t intervals; "
          f"this split ({','.join(map(str, targets))} | {','.join(map(str, fit))}): {sigmas:.2f} sigma at "
          f"{dof:.1f} degrees of freedom (95 % interval: +- {t_interval(0.95, dof):.2f} sigma)")
    return {"speeds": speeds, "sd_percent": 100 * spread / mean, "within_1": result.within(1),
            "within_2": result.within(2), "within_t68": result.within_interval(0.683),
            "within_t95": result.within_interval(0.95), "split_sigmas": sigmas, "split_dof": dof,
            "n_splits": len(result.splits)}


def recover(name, target_set, fit_set, truth, start, amplitudes, bins, options, steps) -> dict:
    """Targets on ``target_set`` at ``truth``; ``name`` inverted on ``fit_set`` from ``start``."""
    print(f"\n{name}: targets on members {target_set['label']} at {name} = {TRUE[name]:g}")
    targets = targets_on(target_set["columns"], truth, amplitudes, bins, options)
    initial = dataclasses.replace(truth, **{name: start})
    print(f"inverted on members {fit_set['label']} from {name} = {start:g}:")
    result = invert_material(fit_set["columns"], [{k: v for k, v in t.items() if k != "members"} for t in targets],
                             (name,), initial, bins=bins, steps=steps, **options)
    value, std, dof = result.values[name], result.std[name], result.dof[name]
    low, high = result.interval(0.95)[name]
    sigmas = abs(value - TRUE[name]) / std
    print(f"recovered {name} = {value:.5g} +- {std:.2g} (1 sigma, {dof:.1f} degrees of freedom; 95 % interval "
          f"{low:.4g} .. {high:.4g}): the truth {TRUE[name]:g} is {sigmas:.2f} sigma away, "
          f"{'inside' if low <= TRUE[name] <= high else 'outside'} the 95 % interval; {len(result.history)} steps, "
          f"{result.evaluations} evaluations, {result.seconds:.0f} s")
    return {"targets": targets, "inversion": result.to_dict(), "value": value, "std": std, "dof": dof,
            "interval_95": [low, high], "truth": TRUE[name], "sigmas_from_truth": sigmas,
            "inside_95": bool(low <= TRUE[name] <= high)}


def invert(args, sets, base, amplitudes, bins, options) -> dict:
    """E, then mu (``--only`` one of them), recovered on the fit set."""
    report = {}
    if args.only in (None, "youngs_modulus"):
        report["youngs_modulus"] = recover("youngs_modulus", *sets, base, args.start_e, amplitudes, bins, options,
                                           args.steps)
    if args.only in (None, "friction"):
        frictional = dataclasses.replace(base, friction=TRUE["friction"])
        report["friction"] = recover("friction", *sets, frictional, START["friction"], amplitudes, bins, options,
                                     args.steps)
    return report


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--ensemble", default="seed-1000Pa")
    parser.add_argument("--targets", default="0,1,2,3", help="members that make the targets")
    parser.add_argument("--fit", default="4,5,6", help="members inverted on")
    parser.add_argument("--depth", type=float, default=0.3, help="m of each column kept")
    parser.add_argument("--amplitudes", default="1e-3", help="m, comma-separated")
    parser.add_argument("--duration", type=float, default=1e-3, help="s")
    parser.add_argument("--n-bins", type=int, default=10)
    parser.add_argument("--bins", default="4,5,6,7,8", help="bins the speed is fitted over, or 'fit' (all reached)")
    parser.add_argument("--start-e", type=float, default=START["youngs_modulus"], help="E to start from, Pa")
    parser.add_argument("--steps", type=int, default=12)
    parser.add_argument("--only", choices=("youngs_modulus", "friction"), default=None)
    parser.add_argument("--arrival", choices=("soft", "rise", "rise-fixed"), default="rise-fixed",
                        help="bin arrivals: the soft peak, the rise through half the peak energy with the bins "
                             "reached decided at each material, or that rise over exactly the listed --bins")
    parser.add_argument("--coverage", action="store_true",
                        help="instead of inverting: the speed at the truth on every member, and how many splits "
                             "of them into targets and fit would land within 1 and 2 sigma")
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    start = time.perf_counter()
    members = jw.load_ensemble(args.ensemble)
    sets = [{"label": text, "columns": [top_of(members[int(k)], args.depth) for k in text.split(",")]}
            for text in (args.targets, args.fit)]
    if set(args.targets.split(",")) & set(args.fit.split(",")):
        parser.error("--targets and --fit must be different packings")
    amplitudes = [float(a) for a in args.amplitudes.split(",")]
    bins = "fit" if args.bins == "fit" else tuple(int(k) for k in args.bins.split(","))
    options = dict(duration=args.duration, n_bins=args.n_bins, arrival=args.arrival)
    base = members[0].material
    assert base.youngs_modulus == TRUE["youngs_modulus"]
    report = {"settings": vars(args)}
    if args.coverage:
        report["coverage"] = coverage_of_splits([top_of(m, args.depth) for m in members], base, amplitudes[0], bins,
                                         options, *(tuple(int(k) for k in text.split(","))
                                                    for text in (args.targets, args.fit)))
    else:
        report.update(invert(args, sets, base, amplitudes, bins, options))
    report["seconds"] = time.perf_counter() - start
    print(f"\nTotal {report['seconds']:.0f} s")
    if args.json:
        with open(args.json, "w") as out:
            json.dump(report, out, indent=2)


if __name__ == "__main__":
    main()
