"""jaxwave against LAMMPS, side by side in one process on this machine.

The same seed column (written by jaxwave as a LAMMPS data file), the same
physics (``pair_style granular hertz/material``, frictionless, then Mindlin
friction mu = 0.5), dt = 1 us, the same 4000-step 1 mm P pulse with the
per-bin kinetic energy recorded every 4 steps (LAMMPS: ``compute
chunk/atom`` + ``fix ave/chunk``). LAMMPS runs with 1 and 2 OpenMP threads,
jaxwave in f64 and f32; every jaxwave case runs once to compile and is
timed on the second run. Then a 16-pulse sweep (1 ms pulses): jaxwave
batched and one by one against LAMMPS running the 16 one after another.
Last, the cost of each model term in jaxwave (a frictionless scene pays
nothing for friction, rotation, damping or bins it does not use).

    python examples/bench_vs_lammps.py [--column seed-1000Pa] [--duration 4e-3] [--sweep-pulses 16]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
import jaxwave as jw  # noqa: E402
from jaxwave.drive import pulse_scene  # noqa: E402
from jaxwave.observe import BinSpec  # noqa: E402
from jaxwave.pulse import pulses  # noqa: E402
from jaxwave.wavespeed import arrival_times, speed_fit  # noqa: E402
from validate_lammps import lammps_pulse  # noqa: E402

AMPLITUDE, PERIOD = 1e-3, 42e-6


def jaxwave_pulse(column, material, precision, duration):
    """(wave speed fitted over the reached bins, seconds of the second run)."""
    jw.pulse(column, "P", AMPLITUDE, duration=duration, material=material, precision=precision)
    res = jw.pulse(column, "P", AMPLITUDE, duration=duration, material=material, precision=precision)
    return res.wave_speed_fit(), res.wall_seconds


def term_costs(column, steps=1000):
    """Particle-steps/s of a P-pulse scene with more and more model terms."""
    base = column.material
    cases = [("Hertz only", base, False),
             ("+ bin observables every 4 steps", base, True),
             ("+ damping (restitution 0.9)", jw.Material(base.youngs_modulus, base.poisson_ratio, base.density,
                                                          damping="coeff_restitution", damping_coefficient=0.9),
              True),
             ("+ Mindlin friction and rotation", jw.Material(base.youngs_modulus, base.poisson_ratio,
                                                              base.density, friction=0.5,
                                                              damping="coeff_restitution",
                                                              damping_coefficient=0.9), True)]
    scene = pulse_scene(column, "P", AMPLITUDE)
    out = []
    for label, material, binned in cases:
        bins = BinSpec(25, column.bed_height, column.group == 0) if binned else None
        rates = [jw.run(scene, material, 1e-6, steps, 4, bins=bins, impact_speed=2 * 2 * np.pi * AMPLITUDE / PERIOD,
                        chunk_steps=steps).particle_steps_per_second for _ in range(3)]
        out.append((label, max(rates[1:])))      # the first run compiles
    return out


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--column", default="seed-1000Pa")
    parser.add_argument("--duration", type=float, default=4e-3)
    parser.add_argument("--sweep-pulses", type=int, default=16)
    parser.add_argument("--sweep-duration", type=float, default=1e-3)
    parser.add_argument("--only", choices=("pulses", "sweep", "terms"), default=None, help="run one part")
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    column = jw.load_column(args.column)
    n, steps = column.n_particles, int(round(args.duration / 1e-6))
    report = {"column": args.column, "n_particles": n, "steps": steps, "cores": os.cpu_count(), "cases": []}
    print(f"{args.column}: {n} particles, {steps} steps of 1 us, 1 mm P pulse, bins every 4 steps; "
          f"{os.cpu_count()} cores\n")
    print("| code | contacts | setting | wall s | particle-steps/s | wave speed, fit (m/s) |")
    print("|---|---|---|---|---|---|")
    best_lammps = {}
    for friction in (0.0, 0.5) if args.only in (None, "pulses") else ():
        contacts = "frictionless" if friction == 0 else "Mindlin mu = 0.5"
        for threads in (1, 2):
            (t, ke), seconds, _ = lammps_pulse(column, AMPLITUDE, PERIOD, args.duration, friction=friction,
                                               threads=threads)
            speed = float(speed_fit(arrival_times(t, ke), column.bed_height))
            rate = n * steps / seconds
            best_lammps[friction] = max(best_lammps.get(friction, (0, 0)), (rate, speed))
            print(f"| LAMMPS | {contacts} | {threads} OpenMP thread{'s' if threads > 1 else ''} | {seconds:.2f} | "
                  f"{rate:.3g} | {speed:.2f} |", flush=True)
            report["cases"].append(dict(code="LAMMPS", friction=friction, setting=f"{threads} threads",
                                        seconds=seconds, rate=rate, speed=speed))
        material = (column.material if friction == 0 else
                    jw.Material(column.material.youngs_modulus, column.material.poisson_ratio,
                                column.material.density, friction=friction))
        for precision in ("f64", "f32"):
            speed, seconds = jaxwave_pulse(column, material, precision, args.duration)
            rate = n * steps / seconds
            ratio = rate / best_lammps[friction][0]
            print(f"| jaxwave | {contacts} | {precision} | {seconds:.2f} | {rate:.3g} ({ratio:.2f}x LAMMPS best) | "
                  f"{speed:.2f} (LAMMPS {best_lammps[friction][1]:.2f}) |", flush=True)
            report["cases"].append(dict(code="jaxwave", friction=friction, setting=precision, seconds=seconds,
                                        rate=rate, ratio=ratio, speed=speed))

    k = args.sweep_pulses
    if args.only not in (None, "sweep"):
        k = 0
    amplitudes = list(np.geomspace(1e-4, 2e-3, k))
    lammps_seconds = k and sum(lammps_pulse(column, a, PERIOD, args.sweep_duration)[1] for a in amplitudes)
    timings = {}
    for batched in (True, False) if k else ():
        pulses(column, "P", amplitudes if batched else amplitudes[:1], duration=16e-6, batched=batched)
        results = pulses(column, "P", amplitudes, duration=args.sweep_duration, batched=batched)
        timings[batched] = sum(r.wall_seconds for r in results)
    if k:
        print(f"\n{k}-pulse sweep of {args.sweep_duration * 1e3:g} ms pulses on {len(jax.local_devices())} "
              "jax device(s):")
        print(f"  LAMMPS one after another (1 thread): {lammps_seconds:.1f} s")
        for batched, seconds in timings.items():
            print(f"  jaxwave {'batched   ' if batched else 'one by one'}: {seconds:.1f} s "
                  f"({lammps_seconds / seconds:.2f}x LAMMPS)")
        report["sweep"] = {"pulses": k, "lammps_seconds": lammps_seconds, "batched_seconds": timings[True],
                           "sequential_seconds": timings[False], "devices": len(jax.local_devices())}
    if args.only not in (None, "terms"):
        return

    print("\nStep cost per model term (jaxwave f64, 1000 steps of the P-pulse scene):")
    print("| terms | particle-steps/s | cost per step vs Hertz only |")
    print("|---|---|---|")
    costs = term_costs(column)
    for label, rate in costs:
        print(f"| {label} | {rate:.3g} | {costs[0][1] / rate:.2f}x |")
    report["terms"] = costs
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
