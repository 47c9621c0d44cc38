"""A 16-pulse P sweep on one seed column: batched (one vmap program) vs the
same 16 pulses one after another, in one process; with ``--ensemble``, one
1 mm P pulse on each of the first N packings of the column's shipped ensemble instead.

    python examples/bench_sweep.py [--column seed-1000Pa] [--duration 1e-3] [--pulses 16] [--ensemble [N]]

Prints pulses per minute for both and the ratio (compile time excluded:
each path runs once to compile first).
"""

import argparse
import time

import numpy as np

import jaxwave as jw
from jaxwave.pulse import pulses


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--column", default="seed-1000Pa")
    parser.add_argument("--duration", type=float, default=1e-3, help="s per pulse")
    parser.add_argument("--pulses", type=int, default=16)
    parser.add_argument("--ensemble", type=int, nargs="?", const=4, default=None,
                        help="the first N (default 4) packings of the column's ensemble")
    args = parser.parse_args()
    column = jw.load_column(args.column)
    timings = {}
    if args.ensemble:
        members = jw.load_ensemble(args.column, args.ensemble)
        n, what = len(members), f"packings of the {args.column} ensemble"
        for batched in (True, False):
            jw.pulse(members, "P", 1e-3, duration=args.duration, batched=batched, progress=False)   # compile
            start = time.perf_counter()
            results = jw.pulse(members, "P", 1e-3, duration=args.duration, batched=batched, progress=False).members
            timings[batched] = time.perf_counter() - start
            speeds = [r.wave_speed_fit() for r in results]
    else:
        amplitudes = list(np.geomspace(1e-4, 2e-3, args.pulses))
        n, what = len(amplitudes), args.column
        for batched in (True, False):
            pulses(column, "P", amplitudes[:2] if not batched else amplitudes, duration=4 * 4e-6, batched=batched)
            start = time.perf_counter()
            results = pulses(column, "P", amplitudes, duration=args.duration, batched=batched)
            timings[batched] = time.perf_counter() - start
            speeds = [r.wave_speed_fit() for r in results]
    print(f"{n} P pulses of {args.duration * 1e3:g} ms on {what} ({column.n_particles} particles each), "
          f"{jax_devices()}")
    for batched, seconds in timings.items():
        print(f"  {'batched   ' if batched else 'one by one'}: {seconds:7.1f} s, {60 * n / seconds:6.1f} pulses/min, "
              f"{n * column.n_particles * round(args.duration / 1e-6) / seconds:.3g} particle-steps/s")
    print(f"  batched / one-by-one speed: {timings[False] / timings[True]:.2f}x")
    print(f"  (last wave speeds: {', '.join(f'{v:.0f}' for v in speeds[:4])}, ... m/s)")


def jax_devices():
    import jax
    return ", ".join(str(d) for d in jax.local_devices())


if __name__ == "__main__":
    main()
