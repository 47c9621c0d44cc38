"""The speed/accuracy trade of each knob, measured on a seed column.

Each case is a 1 mm, 24 kHz pulse on ``--column`` (default seed-1000Pa)
over ``--duration`` (default 2 ms), compared with a reference run (f64,
dt = 0.25 us, records every 4 steps): the relative error of the fitted
wave speed, the largest arrival-time difference over the bins both reached
(in records of 4 us), the largest relative error of a bin's peak kinetic
energy, and the energy drift after the pulse (its spread over its mean).
Knobs: precision, timestep, neighbour skin, record interval, contact model
(damping, Mindlin friction with rotation: physics changes, measured the same
way), the bin convention (Lagrangian bins against the default Eulerian ones:
a change of what is measured) and, for S pulses against their own
reference, the driven depth.

    python examples/speed_accuracy.py [--column seed-1000Pa] [--duration 2e-3] [--out DIR] [--only TEXT ...]

``--only``: run just the cases whose label contains one of the TEXTs (and
the references), and merge their rows into an existing ``speed_accuracy.csv``.

Writes ``speed_accuracy.csv``, ``speed_accuracy.json`` and the Pareto plot
``speed_accuracy.png`` (wall time against wave-speed error) to ``--out``.
"""

from __future__ import annotations

import argparse
import csv
import json
import warnings
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import jaxwave as jw  # noqa: E402

AMPLITUDE = 1e-3
RECORD_TIME = 4e-6      # s between records in every case (record_every = RECORD_TIME / dt)


def measure(column, duration, kind="P", **options):
    """(PulseResult, wall seconds of the second of two identical runs)."""
    options.setdefault("record_every", max(1, int(round(RECORD_TIME / options.get("dt", 1e-6)))))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        jw.pulse(column, kind, AMPLITUDE, duration=duration, **options)
        res = jw.pulse(column, kind, AMPLITUDE, duration=duration, **options)
    return res, res.wall_seconds, [str(w.message) for w in caught if issubclass(w.category, UserWarning)]


def errors(res, ref):
    """Errors of ``res`` against the reference run ``ref`` (same record times)."""
    a, b = res.arrival_times(), ref.arrival_times()
    both = ~np.isnan(a) & ~np.isnan(b)
    step = ref.time[1] - ref.time[0]
    energy = res.bin_kinetic_energy.sum(1) + res.run.pair_energy + res.run.wall_energy
    after = res.time > res.period * res.n_periods + 1e-5
    peak_r, peak_ref = res.bin_kinetic_energy.max(0), ref.bin_kinetic_energy.max(0)
    return {"speed_error": abs(res.wave_speed_fit() / ref.wave_speed_fit() - 1),
            "arrival_error_records": float(np.max(np.abs(a[both] - b[both])) / step) if both.any() else np.nan,
            "bins_reached": int((~np.isnan(a)).sum()), "bins_reached_reference": int((~np.isnan(b)).sum()),
            "peak_ke_error": float(np.max(np.abs(peak_r[both] / peak_ref[both] - 1))) if both.any() else np.nan,
            "energy_drift": float(np.ptp(energy[after]) / energy[after].mean())}


def merged(path, rows):
    """The rows of the table at ``path`` with the non-reference ``rows`` in place of those of the same
    kind and case (new cases at the end); the table's reference rows are kept."""
    with open(path, newline="") as f:
        old = list(csv.DictReader(f))
    new = {(r["kind"], r["case"]): r for r in rows if "reference" not in r["case"]}
    out = [new.pop((r["kind"], r["case"]), r) for r in old]
    return out + list(new.values())


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--column", default="seed-1000Pa")
    parser.add_argument("--duration", type=float, default=2e-3)
    parser.add_argument("--out", type=Path, default=Path("speed-accuracy"))
    parser.add_argument("--only", nargs="+", default=None, help="run only cases whose label contains one of these")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    column = jw.load_column(args.column)
    base = column.material
    r_max = float(column.radius[column.group == 0].max())
    damped = jw.Material(base.youngs_modulus, base.poisson_ratio, base.density, damping="coeff_restitution",
                         damping_coefficient=0.9)
    mindlin = jw.Material(base.youngs_modulus, base.poisson_ratio, base.density, friction=0.5)
    d = 2 * r_max
    cases = [("P", "reference: f64, dt 0.25 us", dict(dt=2.5e-7)),
             ("P", "default: f64, dt 1 us", dict()),
             ("P", "f32, dt 1 us", dict(precision="f32")),
             ("P", "dt 0.5 us", dict(dt=5e-7)),
             ("P", "dt 2 us", dict(dt=2e-6)),
             ("P", "dt 3 us (near the largest accepted)", dict(dt=3e-6)),
             ("P", "f32, dt 2 us", dict(precision="f32", dt=2e-6)),
             ("P", "skin 0.1 r_max", dict(skin=0.1 * r_max)),
             ("P", "skin 0.5 r_max", dict(skin=0.5 * r_max)),
             ("P", "records every 16 us", dict(record_every=16)),
             ("P", "damping e = 0.9 (physics)", dict(material=damped)),
             ("P", "Mindlin mu = 0.5 + rotation (physics)", dict(material=mindlin)),
             ("P", "Lagrangian bins (convention)", dict(binning="lagrangian")),
             ("S", "S reference: depth 2 d, dt 0.25 us", dict(dt=2.5e-7)),
             ("S", "S default: depth 2 d, dt 1 us", dict()),
             ("S", "S depth 1 d", dict(shear_depth=1 * d)),
             ("S", "S depth 4 d", dict(shear_depth=4 * d))]
    if args.only:
        chosen = [c for c in cases if any(text in c[1] for text in args.only)]
        cases = [c for c in cases if "reference" in c[1] and c[0] in {k for k, _, _ in chosen}] + chosen
    rows, refs = [], {}
    print(f"{args.column}, A = 1 mm, {args.duration * 1e3:g} ms\n")
    print("| kind | case | wall s | speed (m/s) | speed error | arrival error (records) | peak KE error | "
          "energy drift | warnings |")
    print("|---|---|---|---|---|---|---|---|---|")
    for kind, label, options in cases:
        res, seconds, caught = measure(column, args.duration, kind, **options)
        refs.setdefault(kind, res)
        row = {"kind": kind, "case": label, "seconds": seconds, "speed": res.wave_speed_fit(),
               **errors(res, refs[kind]), "warnings": " | ".join(caught + res.warnings)}
        rows.append(row)
        print(f"| {kind} | {label} | {seconds:.1f} | {row['speed']:.2f} | {row['speed_error']:.1e} | "
              f"{row['arrival_error_records']:.2f} | {row['peak_ke_error']:.1e} | {row['energy_drift']:.1e} | "
              f"{'yes' if row['warnings'] else ''} |", flush=True)
    if args.only and (args.out / "speed_accuracy.csv").exists():
        rows = merged(args.out / "speed_accuracy.csv", rows)
    with open(args.out / "speed_accuracy.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    (args.out / "speed_accuracy.json").write_text(json.dumps(rows, indent=2, default=float))

    fig, ax = plt.subplots(figsize=(7.5, 4.8))
    for i, row in enumerate(r for r in rows if "reference" not in r["case"]):
        error = max(float(row["speed_error"]), 1e-7)
        ax.plot(float(row["seconds"]), error, "s" if row["kind"] == "S" else "o", color=f"C{i % 10}", label=row["case"])
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("wall time of the pulse (s)")
    ax.set_ylabel("relative wave-speed error vs reference")
    ax.set_title(f"Speed vs accuracy, {args.column}, 1 mm pulses ({args.duration * 1e3:g} ms)")
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.02, 0.5))
    fig.tight_layout()
    fig.savefig(args.out / "speed_accuracy.png", dpi=130)
    print(f"\nwrote {args.out}/speed_accuracy.csv, .json and .png")


if __name__ == "__main__":
    main()
