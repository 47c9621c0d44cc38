"""``jaxwave demo``: a Hertz-collision check, then the paper in miniature on
the shipped seed columns: the constant-velocity compression validation
(Fig. 2, at 0.1 Pa, 1 kPa and 50 kPa), P and S pulses at 100 Pa - 10 kPa,
the results tables, Figs. 3-7, the fitted power laws and a verdict on each
of the paper's four claims.

Speeds are measured where the pulses arrive
(:attr:`jaxwave.PulseResult.speed_below_top`: a fit over the reached bins
below the top bins 20-25, which hold the driven grains and the S drive's
near field), and the claims are judged by :mod:`jaxwave.claims`.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from . import tables
from .column import LL_CHONDRITE
from .engine.runs import run
from .material import Material, hertz_collision_time
from .scene import Scene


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


DEMO_AMPLITUDES = (1e-3, 2e-3)                         # m
DEMO_PRESSURES = (100, 1_000, 10_000)                  # Pa: shipped seed columns, a 100x range
DEMO_DURATION = 5e-3                                   # s: the pulses reach bin ~12 below the top bins
DEMO_COMPRESSIONS = ("seed-0.1Pa", "seed-1000Pa", "seed-50000Pa")
def run_pulses():
    """The P and S pulses of the demo grid: table rows (with the speeds
    measured below the top bins) and the 1 kPa, 1 mm pulses for the figures."""
    from .io import seed_name
    from .pulse import pulses
    from .sweep import result_row

    rows, keep = [], {}
    for pressure in DEMO_PRESSURES:
        name = seed_name(pressure)
        for kind in ("P", "S"):
            for res in pulses(name, kind, DEMO_AMPLITUDES, duration=DEMO_DURATION, batched=False):
                rows.append(result_row(name, res))
                r = rows[-1]
                print(f"  {name:>13} {kind} A = {res.amplitude * 1e3:4.1f} mm: v = {r['speed_below_top']:6.1f} m/s "
                      f"over {r['bins_below_top']:2d} bins below the top, P_stable = {res.stable_pressure:9.4g} Pa, "
                      f"v_y/v_x = {r['vy_over_vx']:.2f}  ({res.wall_seconds:.1f} s)", flush=True)
                if pressure == 1_000 and res.amplitude == 1e-3:
                    keep[kind] = res
    return rows, keep


def main(out: Path):
    """The paper in miniature on the shipped seed columns: Fig. 2, P and S
    pulses at 3 confining pressures, then the study's report of them
    (:func:`jaxwave.study.report`: the ensemble table, fits, Figs. 4, 5 and
    7 and the claims), with Figs. 3 and 6 beside it."""
    from .checks import output_folder
    from .claims import format_claims
    from .compression import SPEEDS, compression_study, report as compression_report
    from .plot import plot_energies, plot_envelopes
    from .study import report
    from .sweep import COLUMNS, write_table

    output_folder(out)
    start = time.perf_counter()
    checks = [collision(v0)[0] for v0 in (0.1, 1.0, 10.0)]
    print("Hertz collision (d = 0.02 m, LL chondrite): duration / eq. (1) - 1 = "
          + ", ".join(f"{r['relative_error']:.1e} at {r['v0']:g} m/s" for r in checks))
    print("\nConstant-velocity compression (Fig. 2):")
    compression = compression_report(compression_study(DEMO_COMPRESSIONS, SPEEDS, progress=False), out)
    print(f"\nP and S pulses ({DEMO_DURATION * 1e3:g} ms; speeds fitted over the reached bins 1-19):")
    rows, keep = run_pulses()
    write_table(out / "sweep.csv", [{k: r[k] for k in COLUMNS} for r in rows])
    write_rows(out / "pulses.csv", rows)
    study = report(rows, out)
    figures = [out / "fig2-compression.png", plot_energies(keep["P"], out / "fig3-energies.png"),
               out / "fig4-p-speed.png", out / "fig5-s-speed.png",
               plot_envelopes([keep["P"], keep["S"]], out / "fig6-envelopes.png"), out / "fig7-speed-vs-stable.png"]
    measured = sum(np.isfinite(r["speed_below_top"]) for r in rows)
    print(f"\nThe paper's claims ({measured} of {len(rows)} pulses measured below the top bins):")
    print(format_claims(study["claims"]))
    seconds = time.perf_counter() - start
    fits = study["fits"].to_dict() if study["fits"] else None
    summary = {"collisions": checks, "compression": compression, "pulses": len(rows), "fits": fits,
               "claims": study["claims"], "seconds": seconds}
    (out / "demo.json").write_text(json.dumps(summary, indent=2, default=float))
    print(f"\nWrote sweep.csv, pulses.csv, ensemble.csv, fits.json, claims.json, demo.json and {len(figures)} "
          f"figures to {out} in {seconds:.0f} s")
    return summary


PULSE_FIELDS = ("column", "confining_pressure", "kind", "amplitude", "speed_below_top", "bins_below_top",
                "wave_speed_fit", "stable_pressure", "vy_over_vx")


def write_rows(path: Path, rows):
    """The demo's pulse table: the speeds measured below the top bins beside
    the all-bin fit (:func:`jaxwave.tables.write_rows`)."""
    tables.write_rows(path, rows, PULSE_FIELDS)
