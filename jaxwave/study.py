"""``jaxwave study``: the reference study's grid, on ensembles, frictionless
and with Mindlin friction, as tables, figures, fits and verdicts.

The grid is ``AMPLITUDES`` x ``PRESSURES`` x P and S pulses, each on every
shipped packing of the pressure (or its first ``ensemble`` members), once
per friction setting (``FRICTIONS``: the shipped LL chondrite, and the same
with Mindlin friction mu = 0.5 and rotation). Each amplitude runs for its
``DURATIONS`` entry: long enough for its slowest pulse to cross most of the
bins below the top. The weak pulses (``SUBTRACTED``) are measured against an
undriven control run (``subtract_control``), since the column's residual
motion is larger than they are.
For each setting, ``OUT/<setting>/`` receives:

* ``sweep.csv``: one row per pulse and packing (a :func:`jaxwave.sweep`
  table: an interrupted study resumes from it, and refuses rows made with
  other settings; the study holds its lock from start to end, so a second
  study on the same folder is refused);
* ``ensemble.csv``: per pulse, the means over packings and their standard
  errors (:func:`jaxwave.sweep.ensemble_table`);
* ``fits.json``: v = a P_stable^b per kind, weighted by the standard errors;
* ``fig4-p-speed.png``, ``fig5-s-speed.png``, ``fig7-speed-vs-stable.png``
  with error bars and the fitted laws;
* ``claims.json``: the four claims' verdicts and numbers (:mod:`jaxwave.claims`),
  the number of pulses and packings, and the pulses' summed wall time.

``OUT/claims.md`` puts the verdicts of every setting in ``OUT`` side by side
(settings may run as separate, concurrent calls).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
from pathlib import Path

import numpy as np

from . import checks, tables

AMPLITUDES = (1e-5, 5e-5, 1e-4, 5e-4, 1e-3, 2e-3, 5e-3, 1e-2)   # m
PRESSURES = (100, 1_000, 10_000, 50_000)                          # Pa
FRICTIONS = {"frictionless": 0.0, "mindlin": 0.5}
# s per amplitude: the bed is 1.82 m tall; the slowest pulse of each amplitude
# (over P_c and kind, from an 8 ms sweep) crosses it, or at least 1 m of it
# for the weak pulses (0.01 mm at 100 Pa: ~64 m/s), within its duration.
DURATIONS = {1e-5: 16e-3, 5e-5: 16e-3, 1e-4: 16e-3, 5e-4: 12e-3, 1e-3: 10e-3, 2e-3: 8e-3, 5e-3: 6e-3,
             1e-2: 4e-3}
LONGEST = max(DURATIONS.values())   # s: an amplitude not in DURATIONS
SUBTRACTED = (1e-5, 5e-5)   # m: amplitudes measured as v - v_control
SPEED = "speed_below_top"
WEAK_METHOD = "momentum"     # the subtracted amplitudes timed by their coherent motion (docs/design.md)


def study(out, *, pressures=PRESSURES, amplitudes=AMPLITUDES, kinds=("P", "S"), frictions=tuple(FRICTIONS),
          ensemble: bool | int = True, duration: float | None = None, subtracted=SUBTRACTED,
          weak_method: str | None = WEAK_METHOD, progress: bool = True, client=None, **pulse_options) -> dict:
    """Run (or resume) the study into the folder ``out``; returns
    {setting: {"claims", "fits", "rows", "means"}}. ``duration`` (s), if
    given, replaces the per-amplitude ``DURATIONS``; the ``subtracted``
    amplitudes (m) run with ``subtract_control`` and are timed by
    ``weak_method`` (``WEAK_METHOD``; None: the pulses' ``method``);
    with a ``distributed.Client``, every pulse is a task on its cluster
    (:func:`jaxwave.sweep`). Every argument is checked (and ``out`` made
    writable) before the first pulse runs."""
    from .io import seed_name
    out, frictions = Path(out), list(dict.fromkeys(frictions))
    unknown = [f for f in frictions if f not in FRICTIONS]
    if unknown:
        raise ValueError(f"frictions must be among {', '.join(FRICTIONS)}, got {unknown[0]!r}")
    columns = [seed_name(p) for p in pressures]
    if weak_method is not None:
        from .pulse_spec import PULSE_METHODS
        checks.one_of("weak_method", weak_method, PULSE_METHODS)
    results, groups = {}, _amplitude_groups(amplitudes, duration, subtracted)
    with contextlib.ExitStack() as held:      # every table locked and checked before the first pulse
        opened = {label: held.enter_context(_open_table(out / label)) for label in frictions}
        for label in frictions:
            results[label] = _one_setting(opened[label], columns, groups, kinds, FRICTIONS[label], ensemble,
                                          dict(progress=progress, client=client), pulse_options, weak_method)
    write_claims_table(out)
    return results


def _open_table(folder: Path) -> tables.Table:
    """``folder/sweep.csv`` (the folder made) open for writing: locked and checked."""
    checks.output_folder(folder, "--out")
    return tables.open_table(folder / "sweep.csv", "--out")


def _one_setting(table: tables.Table, columns, groups: dict, kinds, friction: float, ensemble, running: dict,
                 pulse_options, weak_method: str | None = None) -> dict:
    """One friction setting of :func:`study` into the open ``table``: its
    sweep (``running``: its ``progress`` and ``client``), then its report."""
    from .io import load_column
    from .sweep import sweep
    base = load_column(columns[0]).material
    material = dataclasses.replace(base, friction=friction)
    rows = []
    for (seconds, subtract), group in groups.items():
        options = {**pulse_options, "method": weak_method} if subtract and weak_method else pulse_options
        rows += sweep(columns, group, kinds, table=table, ensemble=ensemble, duration=seconds,
                      subtract_control=subtract, material=material, **running, **options)
    return {"rows": rows, **report(rows, table.path.parent)}


def _amplitude_groups(amplitudes, duration, subtracted) -> dict:
    """{(duration s, subtract_control): [amplitudes, m]}: the study's amplitudes
    grouped by the settings they run with (each group is one sweep)."""
    groups = {}
    for a in amplitudes:
        seconds = duration if duration is not None else DURATIONS.get(float(a), LONGEST)
        groups.setdefault((seconds, float(a) in subtracted), []).append(a)
    return groups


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
    (folder / "claims.json").write_text(json.dumps({"claims": claims, **_cost(rows)}, indent=2))
    return {"means": means, "fits": joint, "claims": claims}


def _cost(rows) -> dict:
    """How many pulses ``rows`` hold, on how many packings per pulse of the
    grid (the most and the fewest of any pulse), and their summed wall time (s)."""
    members = {}
    for r in rows:
        members.setdefault((r["column"], r["kind"], r["amplitude"]), set()).add(r.get("member", 0))
    counts = [len(m) for m in members.values()] or [0]
    return dict(n_pulses=len(rows), n_members=max(counts), n_members_fewest=min(counts),
                pulse_seconds=float(np.nansum([r.get("seconds", np.nan) for r in rows])))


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


def write_claims_table(out) -> None:
    """Write ``OUT/claims.md`` from the ``claims.json`` of every setting in ``OUT`` (if any)."""
    out = Path(out)
    found = {label: json.loads((out / label / "claims.json").read_text()) for label in FRICTIONS
             if (out / label / "claims.json").exists()}
    if found:
        (out / "claims.md").write_text(claims_markdown(found))


def claims_markdown(settings: dict) -> str:
    """A Markdown table of the claims' verdicts and numbers, one column per
    setting ({setting: claims.json content}), and each setting's cost."""
    labels = list(settings)
    lines = ["| claim | " + " | ".join(labels) + " |", "|---|" + "---|" * len(labels)]
    for i, first in enumerate(settings[labels[0]]["claims"]):
        cells = [f"**{settings[s]['claims'][i]['verdict']}**: {settings[s]['claims'][i]['numbers']}"
                 .replace("|", "\\|") for s in labels]   # |v_y| is not a cell border
        lines.append(f"| {i + 1}. {first['claim']} | " + " | ".join(cells) + " |")
    lines.append("")
    for s in labels:
        most, fewest = settings[s]["n_members"], settings[s].get("n_members_fewest", settings[s]["n_members"])
        packings = f"{most}" if fewest == most else f"{fewest}-{most}"
        lines.append(f"- {s}: {settings[s]['n_pulses']} pulses on {packings} packing(s) per pulse of the grid, "
                     f"{settings[s]['pulse_seconds']:.0f} s of summed pulse wall time.")
    return "\n".join(lines) + "\n"
