"""Weak frictionless P pulses timed by their coherent motion, and v = a P^b over them.

Each run is a 0.01 mm P pulse on a shipped column, frictionless, dt = 1 us,
measured against the same column undriven (``subtract_control``) and timed
by ``method="momentum"``: the speed fitted below the top bins, the bins it
reached, the r² of that fit, and the fit over every bin. The power law is
fitted over every run's speed below the top against the confining pressure
(:func:`jaxwave.powerlaw.fit_power_law`, errors from the residuals), and
over each pressure's mean weighted by its standard error.

    python examples/weak_pulse_speeds.py [--runs seed-100Pa:24e-3 seed-50000Pa:8e-3 ...] [--csv FILE]

``--runs``: column:duration (s) pairs (default three packings at each
shipped P_c from 100 Pa to 50 kPa; none: just report the CSV). ``--csv``: write the rows there, and
fit over its rows together with any it held before (a rerun column replaces
its row).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import jaxwave as jw
from jaxwave import tables
from jaxwave.powerlaw import fit_power_law
from jaxwave.pulse import TOP_BINS
from jaxwave.wavespeed import bin_centres

AMPLITUDE = 1e-5
RECORDS = {100: 24e-3, 1000: 12e-3, 10000: 9e-3, 50000: 8e-3}     # Pa: s, the slowest pulse crosses most bins
RUNS = tuple(f"seed-{p}Pa{member}:{d}" for p, d in RECORDS.items() for member in ("", "-1", "-2"))
FIELDS = ("column", "confining_pressure", "duration", "speed_below_top", "bins_below_top", "r2",
          "speed_fit", "bins_fit")


def r_squared(arrivals, height: float) -> float:
    """r² of the straight line through (arrival, bin-centre height) over the reached bins."""
    y = np.asarray(bin_centres(len(arrivals), height))
    ok = np.isfinite(arrivals)
    return float(np.corrcoef(np.asarray(arrivals)[ok], y[ok])[0, 1] ** 2) if ok.sum() >= 3 else float("nan")


def measure(name: str, duration: float) -> dict:
    """One weak pulse's row of FIELDS (Pa, s, m/s)."""
    res = jw.pulse(jw.load_column(name), "P", AMPLITUDE, duration=duration, dt=1e-6,
                   subtract_control=True, method="momentum")
    below = res.below_top()
    height = res.bed_height * (res.n_bins - TOP_BINS) / res.n_bins
    every = res.arrival_times()
    return {"column": name, "confining_pressure": res.confining_pressure, "duration": duration,
            "speed_below_top": below.speed, "bins_below_top": int(below.reached.sum()),
            "r2": r_squared(below.arrivals, height), "speed_fit": res.wave_speed_fit(),
            "bins_fit": int(np.isfinite(every).sum())}


def read_rows(path: Path) -> dict:
    """The rows of an earlier CSV by column name (empty if there is none)."""
    if not path.is_file():
        return {}
    return {row["column"]: {k: int(row[k]) if k.startswith("bins") else row[k] for k in FIELDS}
            for row in tables.read_table(path)}


def write_rows(path: Path, rows: dict):
    """Write ``rows`` ordered by pressure, then column name."""
    ordered = sorted(rows.values(), key=lambda r: (r["confining_pressure"], r["column"]))
    tables.write_rows(path, ordered, FIELDS)


def report(rows: dict):
    """Print each pressure's mean, sd and standard error, the power law over
    every run, and over the means weighted by their standard errors."""
    pressure = np.array([r["confining_pressure"] for r in rows.values()])
    speed = np.array([r["speed_below_top"] for r in rows.values()])
    levels = np.unique(pressure)
    means, errors = [], []
    for p in levels:
        v = speed[pressure == p]
        sd = v.std(ddof=1) if len(v) > 1 else float("nan")
        means.append(v.mean())
        errors.append(sd / np.sqrt(len(v)))
        print(f"P_c = {p:8.0f} Pa  n = {len(v)}  mean = {v.mean():7.2f} m/s  sd = {sd:.2f}  se = {errors[-1]:.2f}")
    if np.isfinite(speed).sum() < 3:
        return
    fit = fit_power_law(pressure, speed)
    print(f"v = a P^b over {fit.n} runs: a = {fit.a:.2f} +- {fit.a_err:.2f} m/s Pa^-b, "
          f"b = {fit.b:.4f} +- {fit.b_err:.4f} (Hertz linear limit 1/6 = {1 / 6:.4f})")
    if len(levels) >= 3 and np.all(np.isfinite(errors)):
        fit = fit_power_law(levels, np.array(means), speed_err=np.array(errors))
        print(f"over the {fit.n} means with their standard errors: a = {fit.a:.2f} +- {fit.a_err:.2f}, "
              f"b = {fit.b:.4f} +- {fit.b_err:.4f}, reduced chi2 = {fit.chi2_reduced:.2f}")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", nargs="*", default=list(RUNS), help="column:duration pairs (s); none: report the CSV")
    parser.add_argument("--csv", type=Path, default=Path("weak_pulse_speeds.csv"))
    args = parser.parse_args()
    rows = read_rows(args.csv)
    for run in args.runs:
        name, duration = run.split(":")
        rows[name] = measure(name, float(duration))
        print({k: (round(v, 4) if isinstance(v, float) else v) for k, v in rows[name].items()}, flush=True)
        write_rows(args.csv, rows)
    report(rows)


if __name__ == "__main__":
    main()
