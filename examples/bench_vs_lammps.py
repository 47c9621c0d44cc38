"""jaxwave against LAMMPS, side by side in one process on this machine.

The same seed column (written by jaxwave as a LAMMPS data file), the same
damped physics (Hertz with a viscoelastic dashpot, eta_n = c a m_eff with
c = 3e6 1/(m s); frictionless, then Mindlin friction mu = 0.5), dt = 1 us,
the same 1 mm P pulse with the per-bin kinetic energy recorded every 4 steps
(LAMMPS: ``compute chunk/atom`` + ``fix ave/chunk``), f64, one LAMMPS thread.
LAMMPS runs ``pair_style granular hertz/material`` and, frictionless, the
legacy ``pair_style gran/hertz/history`` (the same force with k_n = 4/3 E_eff,
gamma_n = c). Every jaxwave case runs once to compile and is timed on the
next runs; each case is timed ``--repeat`` times, interleaved, best kept.

Then, in jaxwave only, a batch of 8 pulses of one kind (8 amplitudes): the
batched program against the same 8 pulses one by one (throughput ratio).
The cost of derivatives against the forward run: examples/bench_gradients.py.

    python examples/bench_vs_lammps.py [--quick] [--column seed-1000Pa] [--duration 4e-3] [--repeat 2]

jaxwave runs as a user runs it: its C++ contact kernel on the CPU, both
cores. ``JAXWAVE_KERNEL=xla`` runs the same cases on the pure-JAX kernel;
``taskset -c 0`` pins everything to one core.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
from pathlib import Path

import jax
import numpy as np

import jaxwave as jw
from jaxwave.engine import native
from jaxwave.pulse import pulses
from jaxwave.wavespeed import arrival_times, speed_fit
from jaxwave.lammps import run_pulse_deck

AMPLITUDE, PERIOD, DT, RECORD_EVERY, N_BINS = 1e-3, 42e-6, 1e-6, 4, 25
DAMPING = 3e6          # viscoelastic eta_n / (a m_eff), 1/(m s)
FRICTION = 0.5


def bench_material(column, friction: float) -> jw.Material:
    m = column.material
    return jw.Material(m.youngs_modulus, m.poisson_ratio, m.density, friction=friction,
                       damping="viscoelastic", damping_coefficient=DAMPING)


def _contact_commands(material: jw.Material, style: str) -> tuple[str, str]:
    """The pair style + coefficients and the wall fix's contact model."""
    e, nu = float(material.youngs_modulus), float(material.poisson_ratio)
    if style == "legacy":
        kn = 4.0 / 3.0 * float(jw.effective_modulus(material))
        model = f"hertz/history {kn!r} 0.0 {DAMPING!r} 0.0 0.0 0"
        return f"pair_style gran/{model}\npair_coeff * *", model
    tangential = (f"tangential mindlin NULL 1.0 {material.friction!r}" if material.frictional
                  else "tangential linear_nohistory 0.0 0.0")
    model = f"hertz/material {e!r} {DAMPING!r} {nu!r} {tangential} damping viscoelastic"
    return f"pair_style granular\npair_coeff * * {model}", f"granular {model}"


def lammps_pulse(column, material: jw.Material, duration: float, style: str = "granular"):
    """((times, bin KE), wall seconds) of the damped P pulse in LAMMPS."""
    pair, wall = _contact_commands(material, style)
    return run_pulse_deck(column, pair, wall, AMPLITUDE, PERIOD, duration, DT, RECORD_EVERY, N_BINS,
                          Path(tempfile.mkdtemp(prefix="jaxwave-bench-")))


def jaxwave_pulse(column, material, duration):
    res = jw.pulse(column, "P", AMPLITUDE, duration=duration, material=material)
    return (res.time, res.bin_kinetic_energy), res.wall_seconds


def pulse_rows(column, duration: float, repeat: int):
    """Rows (code, contacts, style, seconds, rate, fitted speed) and the
    best LAMMPS granular rates, every case timed ``repeat`` times interleaved."""
    cases = [("LAMMPS", 0.0, "granular"), ("LAMMPS", 0.0, "legacy"), ("jaxwave", 0.0, "f64"),
             ("LAMMPS", FRICTION, "granular"), ("jaxwave", FRICTION, "f64")]
    for friction in (0.0, FRICTION):                                        # compile
        jaxwave_pulse(column, bench_material(column, friction), duration)
    best = {}
    for _ in range(repeat):
        for code, friction, style in cases:
            material = bench_material(column, friction)
            run = (lambda: lammps_pulse(column, material, duration, style)) if code == "LAMMPS" else (
                lambda: jaxwave_pulse(column, material, duration))
            (t, ke), seconds = run()
            key = (code, friction, style)
            if key not in best or seconds < best[key][0]:
                best[key] = (seconds, float(speed_fit(arrival_times(t, ke), column.bed_height)))
    return best


def batch_row(column, duration: float, repeat: int, size: int = 8):
    """(batched s, one-by-one s) of ``size`` damped frictionless P pulses."""
    material = bench_material(column, 0.0)
    amplitudes = list(np.geomspace(1e-4, 2e-3, size))
    for batched in (True, False):             # compile
        pulses(column, "P", amplitudes if batched else amplitudes[:1], duration=duration, material=material,
               batched=batched)
    best = {True: np.inf, False: np.inf}
    for _ in range(repeat):
        for batched in (True, False):
            res = pulses(column, "P", amplitudes, duration=duration, material=material, batched=batched)
            best[batched] = min(best[batched], sum(r.wall_seconds for r in res))   # a batch splits its wall
    return best[True], best[False]


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--column", default="seed-1000Pa")
    parser.add_argument("--duration", type=float, default=4e-3, help="pulse duration, s")
    parser.add_argument("--batch-duration", type=float, default=1e-3)
    parser.add_argument("--repeat", type=int, default=2)
    parser.add_argument("--quick", action="store_true", help="short runs (about a minute of timing)")
    parser.add_argument("--only", choices=("pulses", "batch"), default=None, help="run one part")
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    if args.quick:
        args.duration, args.batch_duration, args.repeat = 1e-3, 2e-4, 1
    column = jw.load_column(args.column)
    n, steps = column.n_particles, int(round(args.duration / DT))
    print(f"{args.column}: {n} particles, {steps} steps of 1 us, damped 1 mm P pulse (viscoelastic, "
          f"c = {DAMPING:g} 1/(m s)), bins every {RECORD_EVERY} steps, f64; {os.cpu_count()} cores; "
          f"jax {jax.__version__}; contact kernel: {'C++' if native.available() else 'XLA'} "
          f"(JAXWAVE_KERNEL=xla for the pure-JAX one); best of {args.repeat}\n")
    report = {"column": args.column, "n_particles": n, "steps": steps}
    if args.only in (None, "pulses"):
        best = pulse_rows(column, args.duration, args.repeat)
        print("| code | contacts | setting | wall s | particle-steps/s | vs LAMMPS granular | vs legacy | "
              "fitted speed m/s |")
        print("|---|---|---|---|---|---|---|---|")
        for (code, friction, style), (seconds, speed) in best.items():
            rate = n * steps / seconds
            granular = best[("LAMMPS", friction, "granular")][0] / seconds
            legacy = (f"{best[('LAMMPS', 0.0, 'legacy')][0] / seconds:.2f}x" if friction == 0 else "")
            contacts = "frictionless" if friction == 0 else f"Mindlin mu = {friction:g}"
            print(f"| {code} | {contacts} | {style} | {seconds:.2f} | {rate:.3g} | {granular:.2f}x | {legacy} | "
                  f"{speed:.2f} |", flush=True)
        report["pulses"] = [dict(code=c, friction=f, style=s, seconds=v[0], speed=v[1])
                            for (c, f, s), v in best.items()]
    if args.only in (None, "batch"):
        batched, sequential = batch_row(column, args.batch_duration, args.repeat)
        print(f"\n8 damped frictionless P pulses of {args.batch_duration * 1e3:g} ms on "
              f"{len(jax.local_devices())} jax device(s): batched {batched:.2f} s, one by one {sequential:.2f} s: "
              f"batched throughput {sequential / batched:.2f}x one by one", flush=True)
        report["batch"] = dict(batched=batched, sequential=sequential)
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
