"""Recover Young's modulus from wave speeds, through the simulator.

Target speeds are simulated with E = 2.1e10 Pa (LL chondrite) for 2 mm P
pulses at three confining pressures (the shipped seed columns at 100 Pa,
1 kPa and 10 kPa); ``inverse.invert_material`` starts from E = 5e9 Pa and
recovers E by L-BFGS through the simulator, printing each step. Then the
power law v = a P_stable^b of the sweep is fitted to simulated speeds (0.5, 1
and 2 mm P pulses on seed-1000Pa, 4 ms, fitted over the reached bins: the
demo's runs) *inside* one gradient graph with the simulator, giving
d ln a / d ln E and d b / d ln E.

The speed is measured between bins ``--bins`` (near the piston, so that even
the slow waves of the softest start reach them within ``--duration``).
``--depth`` keeps only the top of each column (lowered onto the wall), for a
quicker run (its unsupported bottom relaxes, so at 10 kPa the lower bins see
that motion too).

    python examples/invert_youngs_modulus.py [--duration 2.5e-3] [--bins 24,20] [--json FILE]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

import jaxwave as jw
from inverse import fit_power_law_traced, invert_material
from jaxwave.differentiable import differentiable_pulse

TRUE_E, START_E = 2.1e10, 5e9
COLUMNS = ("seed-100Pa", "seed-1000Pa", "seed-10000Pa")


def top_of(column: jw.Column, depth: float | None) -> jw.Column:
    """The top ``depth`` m of ``column`` (grains and piston) lowered onto the wall."""
    if depth is None:
        return column
    keep = (column.group == 1) | (column.position[:, 1] > column.bed_height - depth)
    grains = keep & (column.group == 0)
    shift = (column.position[grains, 1] - column.radius[grains]).min()
    return dataclasses.replace(column, position=column.position[keep] - np.array([0.0, shift, 0.0]),
                               radius=column.radius[keep], group=column.group[keep],
                               bed_height=float(column.bed_height - shift))


def invert(columns, truth, bins, amplitude, options) -> dict:
    """Targets at E = TRUE_E on ``columns``; the inversion from START_E."""
    print(f"Targets: {amplitude * 1e3:g} mm P pulses with E = {TRUE_E:.3g} Pa, speed between bins {bins}")
    targets = []
    for name, column in zip(COLUMNS, columns):
        speed = float(differentiable_pulse(column, "P", amplitude, **options).wave_speed(truth, bins=bins))
        targets.append(dict(column=column, kind="P", amplitude=amplitude, wave_speed=speed))
        print(f"  {name}: v = {speed:.3f} m/s")
    print(f"\nInversion from E = {START_E:.3g} Pa:")
    initial = dataclasses.replace(truth, youngs_modulus=START_E)
    result = invert_material(None, targets, ("youngs_modulus",), initial, bins=bins, **options)
    e = result.values["youngs_modulus"]
    print(f"recovered E = {e:.6g} Pa: relative error {e / TRUE_E - 1:.2e} after {len(result.history)} steps "
          f"({result.evaluations} evaluations, {result.seconds:.0f} s); 1 % noise in the speeds would give "
          f"+- {100 * result.std_per_percent['youngs_modulus']:.2f} %")
    return {"targets": [{k: v for k, v in t.items() if k != "column"} for t in targets],
            "inversion": result.to_dict(), "relative_error": e / TRUE_E - 1}


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--depth", type=float, default=None, help="m of each column to keep (default all)")
    parser.add_argument("--duration", type=float, default=2.5e-3, help="s")
    parser.add_argument("--bins", default="24,20", help="the speed's two bins (numbered from the wall)")
    parser.add_argument("--amplitude", type=float, default=2e-3, help="m")
    parser.add_argument("--skip-inversion", action="store_true", help="only the power-law part")
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    bins = tuple(int(b) for b in args.bins.split(","))
    options = dict(duration=args.duration)
    start = time.perf_counter()
    columns = [top_of(jw.load_column(name), args.depth) for name in COLUMNS]
    truth = columns[0].material
    assert truth.youngs_modulus == TRUE_E

    report = {}
    if not args.skip_inversion:
        report.update(invert(columns, truth, bins, args.amplitude, options))

    print("\nPower law v = a P_stable^b from simulated speeds, fitted inside the gradient graph:")
    amplitudes = (5e-4, 1e-3, 2e-3)
    laws = [differentiable_pulse("seed-1000Pa", "P", a, duration=4e-3) for a in amplitudes]
    # stable pressures of the forward runs (P_c + induced), held fixed; the speeds carry the gradient
    pressure = np.array([p.reference.stable_pressure for p in laws])

    def law(log_e):
        material = dataclasses.replace(truth.astype(jnp.float64), youngs_modulus=jnp.exp(log_e))
        speeds = jnp.stack([p.wave_speed(material, bins="fit") for p in laws])
        return jnp.stack(fit_power_law_traced(pressure, speeds))

    log_e = jnp.log(TRUE_E)
    (a, b), (da, db) = jax.jit(lambda x: jax.jvp(law, (x,), (jnp.ones_like(x),)))(log_e)
    print(f"  P_stable = {', '.join(f'{q:.3g}' for q in pressure)} Pa (A = 0.5, 1, 2 mm on seed-1000Pa)")
    print(f"  a = {float(a):.4g} m/s Pa^-b, b = {float(b):.4f}; d ln a / d ln E = {float(da / a):.4f}, "
          f"d b / d ln E = {float(db):.5f}")
    report["power_law"] = {"a": float(a), "b": float(b), "dln_a_dln_E": float(da / a), "db_dln_E": float(db)}
    seconds = time.perf_counter() - start
    print(f"\nTotal {seconds:.0f} s")
    report["seconds"] = seconds
    if args.json:
        with open(args.json, "w") as out:
            json.dump(report, out, indent=2)


if __name__ == "__main__":
    main()
