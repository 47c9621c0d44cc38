"""The reference study's four claims, judged on a table of pulses.

Each ``claim_*`` takes table rows (per pulse, or an ensemble table's means)
and returns {"claim", "verdict", "numbers"}: "holds", "does not hold" or
"not measured" (no measured pulse to judge), with the numbers it rests on.
The speeds are ``key`` (default ``speed_below_top``: fitted over the bins
below the top bins that the pulse reached; see :class:`jaxwave.PulseResult`).
"""

from __future__ import annotations

import numpy as np

from .pulse import MIN_BINS

KEY = "speed_below_top"


def _value(x) -> float:
    """A table cell as a float (None: NaN)."""
    return np.nan if x is None else float(x)

FLAT_SLOPE = 0.05       # claim 1: |d ln v / d ln P_c| below this (Hertz alone gives 1/6)
SAME_SPEED = 0.10       # claim 2: |v_S / v_P - 1| below this
SAME_EXPONENT_P = 0.05  # claim 4: exponents differ if their two-sided p-value is below this


def _slope(x, y):
    """Least-squares d ln y / d ln x, or NaN with fewer than 2 points."""
    ok = np.isfinite(x) & np.isfinite(y)
    return float(np.polyfit(np.log(x[ok]), np.log(y[ok]), 1)[0]) if ok.sum() >= 2 else np.nan


def _verdict(holds) -> str:
    return "not measured" if holds is None else ("holds" if holds else "does not hold")


def claim_speed_vs_confining(rows, key: str = KEY) -> dict:
    """Claim 1: at a given amplitude the speed hardly depends on P_c."""
    slopes = {}
    for kind in ("P", "S"):
        for a in sorted({r["amplitude"] for r in rows}):
            pts = [(r["confining_pressure"], _value(r[key])) for r in rows if r["kind"] == kind
                   and r["amplitude"] == a]
            if pts:
                slopes[f"{kind} {a * 1e3:g} mm"] = _slope(*map(np.array, zip(*pts)))
    known = [v for v in slopes.values() if np.isfinite(v)]
    holds = None if not known else bool(max(abs(v) for v in known) < FLAT_SLOPE)
    text = ", ".join(f"{k}: {v:+.3f}" for k, v in slopes.items())
    return {"claim": "speed nearly independent of P_c at a given amplitude", "verdict": _verdict(holds),
            "numbers": f"d ln v / d ln P_c = {text} (|slope| < {FLAT_SLOPE} holds; Hertz alone: 1/6)"}


def claim_p_equals_s(rows, key: str = KEY) -> dict:
    """Claim 2: P and S pulses of equal amplitude travel at about one speed."""
    speed = {(r["kind"], r["confining_pressure"], r["amplitude"]): _value(r[key]) for r in rows}
    ratios = [speed[("S", p, a)] / speed[("P", p, a)] for (k, p, a) in speed
              if k == "P" and ("S", p, a) in speed and np.isfinite(speed[("S", p, a)] / speed[k, p, a])]
    holds = None if not ratios else bool(max(abs(r - 1) for r in ratios) < SAME_SPEED)
    text = ", ".join(f"{r:.3f}" for r in ratios) or "none measured"
    return {"claim": "P and S speeds about equal at equal amplitude", "verdict": _verdict(holds),
            "numbers": f"v_S / v_P = {text} (within {SAME_SPEED:.0%} of 1 holds)"}


def claim_s_becomes_p(rows) -> dict:
    """Claim 3: below the top bins an S pulse's envelope is dominated by v_y."""
    ratios = [_value(r["vy_over_vx"]) for r in rows if r["kind"] == "S" and _value(r["bins_below_top"]) >= MIN_BINS]
    holds = None if not ratios else bool(min(ratios) > 1)
    text = ", ".join(f"{v:.2f}" for v in ratios) or "none measured"
    return {"claim": "S -> P below the top bins (v_y dominates the envelope)", "verdict": _verdict(holds),
            "numbers": f"S pulses, median over reached bins 1-19 of peak |v_y| / peak |v_x| = {text} (> 1 holds)"}


def claim_one_power_law(joint) -> dict:
    """Claim 4: P and S follow one power law in the stable pressure."""
    if joint is None or joint.p_value is None:
        return {"claim": "one power law v = a P_stable^b for P and S", "verdict": _verdict(None),
                "numbers": "too few measured pulses to fit both kinds"}
    f = joint.fits
    return {"claim": "one power law v = a P_stable^b for P and S",
            "verdict": _verdict(bool(joint.p_value >= SAME_EXPONENT_P)),
            "numbers": f"b_P = {f['P'].b:.3f} +- {f['P'].b_err:.3f}, b_S = {f['S'].b:.3f} +- {f['S'].b_err:.3f}, "
                       f"a_P = {f['P'].a:.3g}, a_S = {f['S'].a:.3g}; b_P - b_S = {joint.exponent_difference:.3f} "
                       f"+- {joint.exponent_difference_err:.3f}, p = {joint.p_value:.2g} "
                       f"(p >= {SAME_EXPONENT_P} holds)"}


def format_claims(claims) -> str:
    """The verdicts of ``claims`` as numbered lines, each with the numbers it rests on."""
    return "\n".join(f"  {i}. {c['claim']}: {c['verdict'].upper()}\n     {c['numbers']}"
                     for i, c in enumerate(claims, start=1))
