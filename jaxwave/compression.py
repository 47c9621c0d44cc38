"""Constant-velocity compression, the paper's validation (§2.1, Fig. 2).

The piston enters a prepared column at constant speed u and drives a
compaction front down the bed; the front's speed v_w is measured like a
pulse's (:mod:`jaxwave.wavespeed`, ``method="front"``). Behind the front the
grains move with the piston, so momentum balance across the front gives the
induced pressure P_ind = rho_bulk v_w u, where rho_bulk = phi rho is the
bed's bulk density. Sánchez, Scheeres & Quillen (2022) report the trend

    v_w = C (P_c + P_ind)^(1/6),

the Hertzian effective-medium exponent, with the stable pressure including
the front's own P_ind; this self-consistent curve flattens at low P_c,
where P_ind dominates. :func:`sanchez_speed` solves it for v_w and
:func:`fit_sanchez_prefactor` fits C (their curve's level is not given in
the paper, so C is fitted to the runs; the shape is the comparison).
"""

from __future__ import annotations

import numpy as np

from . import tables
from .column import Column
from .powerlaw import fit_power_law

SPEEDS = (0.1, 1.0, 10.0)        # m/s: the paper's piston speeds
SANCHEZ_EXPONENT = 1.0 / 6.0
PREFACTOR_GUESS = 26.0           # m/s Pa^(-1/6): measured level of the trend, used only to size runs
REACH_BIN = 6                    # a run lasts until the front has passed this bin (from 1), with a margin
SAFETY = 0.8                     # the front is assumed this much slower than the guess


def sanchez_speed(confining_pressure, speed, bulk_density, prefactor: float = PREFACTOR_GUESS):
    """Front speed v_w (m/s) solving v_w = C (P_c + rho_bulk v_w u)^(1/6).

    ``confining_pressure`` Pa and ``speed`` u m/s (broadcast), ``bulk_density``
    kg/m^3, ``prefactor`` C m/s Pa^(-1/6). The fixed point is unique
    (the right side grows as v_w^(1/6)), found by Newton's method in ln v_w.
    """
    p, u = np.broadcast_arrays(np.asarray(confining_pressure, float), np.asarray(speed, float))
    v = prefactor * (p + bulk_density * u * prefactor) ** SANCHEZ_EXPONENT        # a start above the root
    for _ in range(50):
        ind = bulk_density * v * u
        residual = np.log(v) - np.log(prefactor) - SANCHEZ_EXPONENT * np.log(p + ind)
        slope = 1.0 - SANCHEZ_EXPONENT * ind / (p + ind)                         # d residual / d ln v, in (5/6, 1]
        v = v * np.exp(-residual / slope)
    return v


def fit_sanchez_prefactor(confining_pressure, induced_pressure, front_speed) -> float:
    """Least-squares C (in ln v) of v_w = C (P_c + P_ind)^(1/6) over the runs (Pa, Pa, m/s)."""
    p, ind, v = (np.asarray(x, float) for x in (confining_pressure, induced_pressure, front_speed))
    ok = np.isfinite(v) & np.isfinite(ind) & (v > 0) & (p + ind > 0)
    if not ok.any():
        raise ValueError("no run with a finite front speed and stable pressure to fit")
    return float(np.exp(np.mean(np.log(v[ok]) - SANCHEZ_EXPONENT * np.log(p[ok] + ind[ok]))))


def bulk_density(column: Column) -> float:
    """phi rho of the bed, kg/m^3."""
    return column.packing_fraction * column.material.density


def run_duration(column: Column, speed: float) -> float:
    """Simulated time (s) for the front at piston speed ``speed`` (m/s) to
    pass bin ``REACH_BIN`` of 25, if it is no slower than ``SAFETY`` of the
    trend with ``PREFACTOR_GUESS``."""
    distance = column.bed_height * (1.0 - (REACH_BIN - 1) / 25.0)
    guess = sanchez_speed(column.confining_pressure, speed, bulk_density(column))
    return float(distance / (SAFETY * guess))


def compression_study(columns, speeds=SPEEDS, *, table=None, progress: bool = True, **pulse_options) -> list[dict]:
    """Constant-velocity compressions of every column at every piston speed
    (m/s), each run long enough for its front to cross the measurement window
    (:func:`run_duration`); returns the sweep table rows, each with
    ``bulk_density`` (kg/m^3) and the momentum-balance estimate
    ``induced_pressure_momentum`` = rho_bulk v_w u (Pa). ``table``: a CSV
    that an interrupted study resumes (:func:`jaxwave.sweep`), locked for
    the whole study (another process writing it is refused at once)."""
    from tqdm.auto import tqdm

    from .sweep import named_columns, sweep

    named = named_columns(columns)
    for u in speeds:
        if not np.isfinite(u) or not u > 0:
            raise ValueError(f"piston speeds must be > 0 m/s, got {u}")
    rows = []
    with tables.writing(table) as handle, tqdm(total=len(named) * len(speeds), unit="run",
                                               disable=not progress) as bar:
        for original, (name, _, column) in zip(columns, named):
            for u in speeds:
                duration = run_duration(column, u)
                for row in sweep([original], [u], ("compression",), table=handle,
                                 progress=False, duration=duration, **pulse_options):
                    row["bulk_density"] = bulk_density(column)
                    speed = row["wave_speed_fit"]
                    row["induced_pressure_momentum"] = row["bulk_density"] * u * (np.nan if speed is None else speed)
                    rows.append(row)
                bar.update()
    return rows


def fit_trends(rows):
    """(C of :func:`fit_sanchez_prefactor`, the free power law
    :func:`jaxwave.powerlaw.fit_power_law` of v_w against P_c + P_ind) of a study's rows."""
    p, ind, v = (np.array([np.nan if r[k] is None else r[k] for r in rows], float)
                 for k in ("confining_pressure", "induced_pressure", "wave_speed_fit"))
    return fit_sanchez_prefactor(p, ind, v), fit_power_law(p + ind, v)


def report(rows, out) -> dict:
    """Write Fig. 2 (``fig2-compression.png``) to the folder ``out``, print
    the study's table and fits, and return them as a JSON-ready dict."""
    from pathlib import Path

    from .plot import plot_compression

    prefactor, free = fit_trends(rows)
    density = float(np.mean([r["bulk_density"] for r in rows]))
    plot_compression(rows, lambda p, u: sanchez_speed(p, u, density, prefactor), prefactor,
                     Path(out) / "fig2-compression.png", free_fit=free)
    print(f"{'column':>13} {'u (m/s)':>8} {'v_w (m/s)':>10} {'P_ind (Pa)':>11} {'rho v u (Pa)':>12}")
    for r in rows:
        print(f"{r['column']:>13} {r['amplitude']:8g} {r['wave_speed_fit'] or np.nan:10.1f} "
              f"{r['induced_pressure'] or np.nan:11.4g} {r['induced_pressure_momentum']:12.4g}")
    print(f"Sánchez trend v = C (P_c + P_ind)^(1/6): C = {prefactor:.4g} m/s Pa^-1/6; "
          f"free fit: v = {free.a:.4g} (P_c + P_ind)^({free.b:.4f} +- {free.b_err:.4f})")
    return {"sanchez_prefactor": prefactor, "free_fit": free.to_dict(), "runs": len(rows)}
