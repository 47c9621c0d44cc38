"""``jaxwave demo``: a Hertz-collision check, then the paper in miniature on
the shipped seed columns: the constant-velocity compression validation
(Fig. 2, at 0.1 Pa, 1 kPa and 50 kPa), P and S pulses at 100 Pa - 50 kPa,
the results table, Figs. 3-7 and the fitted power laws."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from .material import Material, hertz_collision_time
from .scene import Scene
from .column import LL_CHONDRITE
from .simulate import run


def contact_duration(time, gap):
    """Length (s) of the interval where ``gap`` (T,) < 0, both crossings
    interpolated linearly between records."""
    inside = np.flatnonzero(gap < 0)
    a, b = inside[0], inside[-1]
    t_in = time[a - 1] + (time[a] - time[a - 1]) * gap[a - 1] / (gap[a - 1] - gap[a])
    t_out = time[b] + (time[b + 1] - time[b]) * gap[b] / (gap[b] - gap[b + 1])
    return t_out - t_in


def collision(v0: float = 1.0, radius: float = 0.01):
    """Two equal grains approaching at ``v0`` (m/s): duration vs eq. (1)."""
    mat = Material(**LL_CHONDRITE)
    t_c = float(hertz_collision_time(mat, 2 * radius, v0))
    dt = t_c / 400
    gap0 = 0.05 * v0 * t_c
    scene = Scene(np.array([[0.0, 0.0, 0.0], [2 * radius + gap0, 0.0, 0.0]]), np.full(2, radius),
                  np.array([[v0 / 2, 0, 0], [-v0 / 2, 0, 0]]))
    res = run(scene, mat, dt, 560, trajectory=True)
    gap = res.position[:, 1, 0] - res.position[:, 0, 0] - 2 * radius
    duration = contact_duration(res.time, gap)
    restitution = (res.velocity[-1, 1, 0] - res.velocity[-1, 0, 0]) / v0
    return dict(v0=v0, eq1_collision_time=t_c, measured_duration=duration,
                relative_error=duration / t_c - 1.0, restitution=restitution,
                energy_excursion=float(np.ptp(res.total_energy) / res.total_energy[0])), res


DEMO_AMPLITUDES = (5e-4, 1e-3, 2e-3)   # m
DEMO_DURATION = 4e-3                   # s
DEMO_COMPRESSIONS = ("seed-0.1Pa", "seed-1000Pa", "seed-50000Pa")


def main(out: Path):
    """The paper in miniature on the shipped seed columns: Fig. 2, P and S
    pulses at 4 confining pressures, the table, Figs. 3-7 and the fitted laws."""
    from .powerlaw import fit_power_law_by_kind

    from .compression import SPEEDS, compression_study, report

    from .plot import plot_energies, plot_envelopes, plot_speed_vs_confining, plot_speed_vs_stable
    from .pulse import pulses
    from .seeds import SEED_PRESSURES, seed_name
    from .sweep import result_row, write_table

    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    checks = [collision(v0)[0] for v0 in (0.1, 1.0, 10.0)]
    print("Hertz collision (d = 0.02 m, LL chondrite): duration / eq. (1) - 1 = "
          + ", ".join(f"{r['relative_error']:.1e} at {r['v0']:g} m/s" for r in checks))
    print("\nConstant-velocity compression (Fig. 2):")
    compression = report(compression_study(DEMO_COMPRESSIONS, SPEEDS, progress=False), out)
    print("\nP and S pulses:")
    rows, keep = [], {}
    names = [seed_name(p) for p in sorted(SEED_PRESSURES)]
    for name in names:
        for kind in ("P", "S"):
            results = pulses(name, kind, DEMO_AMPLITUDES, duration=DEMO_DURATION, batched=False)
            for res in results:
                rows.append(result_row(name, res))
                print(f"  {name:>13} {kind} A = {res.amplitude * 1e3:4.1f} mm: v = {res.wave_speed_fit():6.1f} m/s, "
                      f"P_stable = {res.stable_pressure:9.4g} Pa  ({res.wall_seconds:.1f} s)", flush=True)
                if name == "seed-1000Pa" and res.amplitude == 1e-3:
                    keep[kind] = res
    write_table(out / "sweep.csv", rows)
    joint = fit_power_law_by_kind(rows, pressure_key="stable_pressure", speed_key="wave_speed_fit")
    (out / "fits.json").write_text(json.dumps(joint.to_dict(), indent=2))
    figures = [out / "fig2-compression.png", plot_energies(keep["P"], out / "fig3-energies.png"),
               plot_speed_vs_confining(rows, "P", out / "fig4-p-speed.png"),
               plot_speed_vs_confining(rows, "S", out / "fig5-s-speed.png"),
               plot_envelopes([keep["P"], keep["S"]], out / "fig6-envelopes.png"),
               plot_speed_vs_stable(rows, joint.fits, out / "fig7-speed-vs-stable.png")]
    print("\nFitted v = a P_stable^b (m/s, Pa):")
    for kind, f in joint.fits.items():
        print(f"  {kind}: a = {f.a:.4g} +- {f.a_err:.2g}, b = {f.b:.4f} +- {f.b_err:.4f} (n = {f.n})")
    if joint.p_value is not None:
        print(f"  b_P - b_S = {joint.exponent_difference:.4f} +- {joint.exponent_difference_err:.4f} "
              f"(p = {joint.p_value:.3g})")
    seconds = time.perf_counter() - start
    summary = {"collisions": checks, "compression": compression, "pulses": len(rows), "fits": joint.to_dict(),
               "seconds": seconds}
    (out / "demo.json").write_text(json.dumps(summary, indent=2, default=float))
    print(f"\nWrote {out / 'sweep.csv'}, {out / 'fits.json'} and {len(figures)} figures to {out} "
          f"in {seconds:.0f} s")
    return summary
