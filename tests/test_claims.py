"""The reference study's claims, judged on tables of known speeds."""

import numpy as np
import pytest

from jaxwave.claims import claim_p_equals_s, claim_s_becomes_p, claim_speed_vs_confining


def table(exponent, s_factor=1.0, vy_over_vx=3.0, bins=10):
    return [{"kind": kind, "confining_pressure": p, "amplitude": a,
             "speed_below_top": 200.0 * (p / 1e3) ** exponent * (s_factor if kind == "S" else 1.0),
             "bins_below_top": bins, "vy_over_vx": vy_over_vx}
            for kind in ("P", "S") for p in (100.0, 1e3, 1e4) for a in (1e-3, 2e-3)]


def test_speed_independent_of_confining_pressure_holds_only_when_flat():
    assert claim_speed_vs_confining(table(0.0))["verdict"] == "holds"
    hertz = claim_speed_vs_confining(table(1 / 6))
    assert hertz["verdict"] == "does not hold" and "+0.167" in hertz["numbers"]


@pytest.mark.parametrize("s_factor, verdict", [(1.05, "holds"), (0.8, "does not hold")])
def test_p_equals_s_compares_each_pair(s_factor, verdict):
    claim = claim_p_equals_s(table(0.1, s_factor))
    assert claim["verdict"] == verdict and f"{s_factor:.3f}" in claim["numbers"]


def test_unmeasured_pulses_give_no_verdict():
    rows = table(0.0, vy_over_vx=3.0, bins=1)
    for r in rows:
        r["speed_below_top"] = np.nan
    assert claim_speed_vs_confining(rows)["verdict"] == "not measured"
    assert claim_p_equals_s(rows)["verdict"] == "not measured"
    assert claim_s_becomes_p(rows)["verdict"] == "not measured"
    assert claim_s_becomes_p(table(0.0, vy_over_vx=0.5))["verdict"] == "does not hold"
