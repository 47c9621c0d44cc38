"""``jaxwave study``: the reference study's grid, on ensembles, frictionless
and with Mindlin friction, as tables, figures, fits and verdicts.

The grid is ``AMPLITUDES`` x ``PRESSURES`` x P and S pulses, each on every
shipped packing of the pressure (or its first ``ensemble`` members), run
``DURATION`` long, once per friction setting (``FRICTIONS``: the shipped
LL chondrite, and the same with Mindlin friction mu = 0.5 and rotation).
For each setting, ``OUT/<setting>/`` receives:

* ``sweep.csv``: one row per pulse and packing (a :func:`jaxwave.sweep`
  table: an interrupted study resumes from it, and refuses rows made with
  other settings);
* ``ensemble.csv``: per pulse, the means over packings and their standard
  errors (:func:`jaxwave.sweep.ensemble_table`);
* ``fits.json``: v = a P_stable^b per kind, weighted by the standard errors;
* ``fig4-p-speed.png``, ``fig5-s-speed.png``, ``fig7-speed-vs-stable.png``
  with error bars and the fitted laws;
* ``claims.json``: the four claims' verdicts and numbers (:mod:`jaxwave.claims`).

``OUT/claims.md`` puts both settings' verdicts side by side.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from . import checks

AMPLITUDES = (1e-5, 5e-5, 1e-4, 5e-4, 1e-3, 2e-3, 5e-3, 1e-2)   # m
PRESSURES = (100, 1_000, 10_000, 50_000)                          # Pa
FRICTIONS = {"frictionless": 0.0, "mindlin": 0.5}
DURATION = 16e-3   # s: the slowest pulses (0.01 mm at 100 Pa, ~64 m/s) cross the bins below the top in ~12 ms
SPEED = "speed_below_top"


def study(out, *, pressures=PRESSURES, amplitudes=AMPLITUDES, kinds=("P", "S"), frictions=tuple(FRICTIONS),
          ensemble: bool | int = True, duration: float = DURATION, progress: bool = True, **pulse_options) -> dict:
    """Run (or resume) the study into the folder ``out``; returns
    {setting: {"claims", "fits", "rows", "means"}}. Every argument is checked
    (and ``out`` made writable) before the first pulse runs."""
    from .seeds import seed_name
    out = Path(out)
    unknown = [f for f in frictions if f not in FRICTIONS]
    if unknown:
        raise ValueError(f"frictions must be among {', '.join(FRICTIONS)}, got {unknown[0]!r}")
    for label in frictions:
        (out / label).mkdir(parents=True, exist_ok=True)
        checks.writable_file(out / label / "sweep.csv", "--out")
    columns = [seed_name(p) for p in pressures]
    results, start = {}, time.perf_counter()
    for label in frictions:
        results[label] = _one_setting(out / label, columns, amplitudes, kinds, FRICTIONS[label], ensemble,
                                      duration, progress, pulse_options)
    (out / "claims.md").write_text(claims_markdown({k: v["claims"] for k, v in results.items()},
                                                   time.perf_counter() - start))
    return results


def _one_setting(folder: Path, columns, amplitudes, kinds, friction: float, ensemble, duration, progress,
                 pulse_options) -> dict:
    """One friction setting of :func:`study`: its sweep, then its report."""
    from .seeds import load_column
    from .sweep import sweep
    base = load_column(columns[0]).material
    material = dataclasses.replace(base, friction=friction)
    folder.mkdir(parents=True, exist_ok=True)
    rows = sweep(columns, amplitudes, kinds, table=folder / "sweep.csv", ensemble=ensemble, duration=duration,
                 material=material, progress=progress, **pulse_options)
    return {"rows": rows, **report(rows, folder)}


def report(rows: list[dict], folder: Path) -> dict:
    """The ensemble table, fits, Figs. 4, 5 and 7 and the claims of a study's
    per-packing ``rows``, written to ``folder``."""
    from .claims import claim_one_power_law, claim_p_equals_s, claim_s_becomes_p, claim_speed_vs_confining
    from .plot import plot_speed_vs_confining, plot_speed_vs_stable
    from .sweep import ensemble_table, write_ensemble_table
    means = ensemble_table(rows)
    write_ensemble_table(folder / "ensemble.csv", means)
    joint = _fits(means)
    (folder / "fits.json").write_text(json.dumps(joint.to_dict() if joint else None, indent=2))
    plot_speed_vs_confining(means, "P", folder / "fig4-p-speed.png", key=SPEED)
    plot_speed_vs_confining(means, "S", folder / "fig5-s-speed.png", key=SPEED)
    measured = [r for r in means if np.isfinite(r[SPEED]) and np.isfinite(r["stable_pressure"])]
    plot_speed_vs_stable(measured, joint.fits if joint else {}, folder / "fig7-speed-vs-stable.png", key=SPEED)
    claims = [claim_speed_vs_confining(means), claim_p_equals_s(means), claim_s_becomes_p(means),
              claim_one_power_law(joint)]
    (folder / "claims.json").write_text(json.dumps(claims, indent=2))
    return {"means": means, "fits": joint, "claims": claims}


def _fits(means):
    """v = a P_stable^b per kind over the measured means, weighted by their
    standard errors where every point has one (else unweighted); None if a
    kind has fewer than 3 points."""
    from .powerlaw import fit_power_law_by_kind
    measured = [r for r in means if np.isfinite(r[SPEED]) and np.isfinite(r["stable_pressure"])]
    kinds = {r["kind"] for r in measured}
    if kinds != {"P", "S"} or min(sum(r["kind"] == k for r in measured) for k in kinds) < 3:
        return None
    weighted = all(np.isfinite(r[f"{SPEED}_error"]) and r[f"{SPEED}_error"] > 0 for r in measured)
    return fit_power_law_by_kind(measured, pressure_key="stable_pressure", speed_key=SPEED,
                                 speed_err_key=f"{SPEED}_error" if weighted else None)


def claims_markdown(claims: dict, seconds: float) -> str:
    """A Markdown table of the claims' verdicts and numbers, one column per setting."""
    settings = list(claims)
    lines = ["| claim | " + " | ".join(settings) + " |", "|---|" + "---|" * len(settings)]
    for i, first in enumerate(claims[settings[0]]):
        cells = [f"**{claims[s][i]['verdict']}**: {claims[s][i]['numbers']}" for s in settings]
        lines.append(f"| {i + 1}. {first['claim']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + f"\n\nStudy time: {seconds:.0f} s this call.\n"
