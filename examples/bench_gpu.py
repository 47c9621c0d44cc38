"""Throughput on the default jax device (a GPU when there is one) and the
projected time of the paper's full grid.

Prints particle-steps/s (f64, 1 mm P pulse on seed-1000Pa, per-bin records
every 4 steps) for:
- one pulse (the ``jaxwave.pulse`` driver);
- a batched ensemble of 64 pulses (64 amplitudes, ``jaxwave.pulse.pulses``, one
  ``vmap``-batched program);
and, from the batched throughput, the projected time of the paper's grid:
8 amplitudes x 4 confining pressures (the shipped seed columns) x P and S,
each pulse long enough for its front to pass bin 7 (the measurement
window's far end), using the lower-bound speed v = 22 P_c^0.18 m/s of
``docs/design.md`` §5 with a 25 % margin. Every case runs once to compile
and is timed on its second run. Under 8 minutes on one GPU; ``--quick`` runs
small sizes in about a minute on CPU.

    python examples/bench_gpu.py [--quick] [--batch 64] [--duration 2e-3] [--precision f64]
"""

from __future__ import annotations

import argparse
import time

import jax
import numpy as np

import jaxwave as jw
from jaxwave.pulse import pulses
from jaxwave.io import SEED_PRESSURES, seed_name

GRID_AMPLITUDES = np.geomspace(1e-5, 1e-2, 8)     # m, 0.01-10 mm
FAR_BIN = 7                                        # the measurement window's far bin (numbered from 1)
N_BINS = 25


def grid_duration(column) -> float:
    """s: the front's time from the piston to the far bin's centre at the
    lower-bound speed, with a 25 % margin, plus 0.5 ms."""
    distance = column.bed_height * (N_BINS - (FAR_BIN - 0.5)) / N_BINS
    speed = 22.0 * float(column.confining_pressure) ** 0.18
    return 1.25 * distance / speed + 5e-4


def timed_pulses(column, amplitudes, duration, precision) -> float:
    """Wall seconds of the second (compiled) batched run."""
    pulses(column, "P", amplitudes, duration=duration, precision=precision, batched=len(amplitudes) > 1)
    start = time.perf_counter()
    pulses(column, "P", amplitudes, duration=duration, precision=precision, batched=len(amplitudes) > 1)
    return time.perf_counter() - start


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--column", default="seed-1000Pa")
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--duration", type=float, default=2e-3, help="s per timed pulse")
    parser.add_argument("--precision", default="f64", choices=("f64", "f32"))
    parser.add_argument("--quick", action="store_true", help="small sizes (a CPU check)")
    args = parser.parse_args()
    if args.quick:
        args.batch, args.duration = 4, 1e-4
    device = jax.devices()[0]
    print(f"device: {device.platform} {device.device_kind} ({len(jax.devices())} device(s)), jax {jax.__version__}, "
          f"{args.precision}\n")
    column = jw.load_column(args.column)
    steps = int(round(args.duration / 1e-6))
    n = column.n_particles

    single = timed_pulses(column, [1e-3], args.duration, args.precision)
    single_rate = n * steps / single
    print(f"one pulse: {n} particles x {steps} steps in {single:.2f} s: {single_rate:.3g} particle-steps/s",
          flush=True)
    amplitudes = list(np.geomspace(1e-4, 2e-3, args.batch))
    batched = timed_pulses(column, amplitudes, args.duration, args.precision)
    batch_rate = args.batch * n * steps / batched
    print(f"{args.batch} pulses batched: {batched:.2f} s: {batch_rate:.3g} particle-steps/s "
          f"({batch_rate / single_rate:.2f}x one pulse)\n", flush=True)

    print("| column | particles | pulse duration ms | particle-steps (8 amplitudes x P, S) |")
    print("|---|---|---|---|")
    total = 0.0
    for pressure in sorted(SEED_PRESSURES):
        grid_column = jw.load_column(seed_name(pressure))
        duration = grid_duration(grid_column)
        work = 2 * len(GRID_AMPLITUDES) * grid_column.n_particles * duration / 1e-6
        total += work
        print(f"| {seed_name(pressure)} | {grid_column.n_particles} | {duration * 1e3:.1f} | {work:.3g} |")
    print(f"\nprojected full grid ({2 * len(GRID_AMPLITUDES) * len(SEED_PRESSURES)} pulses) at the batched rate: "
          f"{total / batch_rate / 60:.1f} min (one pulse at a time: {total / single_rate / 60:.1f} min)")


if __name__ == "__main__":
    main()
