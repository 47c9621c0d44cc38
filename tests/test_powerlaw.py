"""Power-law fits (jaxwave.powerlaw) against closed-form log-log least squares (numpy lstsq)."""

import csv
import json
import math

import numpy as np
import pytest

from inverse import fit_power_law, fit_power_law_by_kind, fit_table, read_table

PRESSURE = np.geomspace(10.0, 1e4, 24)  # Pa


def noisy_speed(pressure, a, b, noise, seed):
    """m/s: a * P**b times log-normal scatter of std ``noise``."""
    return a * pressure**b * np.exp(noise * np.random.default_rng(seed).normal(size=len(pressure)))


def closed_form(design, y, w=None):
    """Weighted least squares by lstsq: coefficients, covariance s^2 (X^T W X)^-1, s."""
    w = np.ones(len(y)) if w is None else w
    root = np.sqrt(w)
    coef, *_ = np.linalg.lstsq(design * root[:, None], y * root, rcond=None)
    s2 = np.sum(w * (y - design @ coef) ** 2) / (len(y) - design.shape[1])
    return coef, s2 * np.linalg.inv(design.T @ (w[:, None] * design)), math.sqrt(s2)


def closed_power_law(pressure, speed, w=None):
    """(a, b, a_err, b_err, covariance, s) of v = a P^b from the log-log closed form."""
    coef, cov, s = closed_form(np.column_stack([np.ones(len(pressure)), np.log(pressure)]), np.log(speed), w)
    a = math.exp(coef[0])
    return a, coef[1], a * math.sqrt(cov[0, 0]), math.sqrt(cov[1, 1]), cov, s


def kind_table(b_p, b_s, noise, seed, n=15):
    """Rows like PulseResult.summary(): P and S kinds on the same pressures."""
    pressure = np.geomspace(20.0, 5e3, n)
    rows = []
    for i, (kind, a, b) in enumerate([("P", 160.0, b_p), ("S", 95.0, b_s)]):
        for p, v in zip(pressure, noisy_speed(pressure, a, b, noise, seed + i)):
            rows.append({"kind": kind, "confining_pressure": 0.8 * float(p), "stable_pressure": float(p),
                         "wave_speed": float(v)})
    return rows


def test_noiseless_recovery():
    fit = fit_power_law(PRESSURE, 87.3 * PRESSURE**0.27)
    assert fit.a == pytest.approx(87.3, rel=1e-8)
    assert fit.b == pytest.approx(0.27, rel=1e-8)
    assert fit.n == len(PRESSURE)
    np.testing.assert_allclose(fit.predict(PRESSURE), 87.3 * PRESSURE**0.27, rtol=1e-8)
    assert fit.a_boot_err is None and fit.b_boot_err is None


def test_noisy_matches_closed_form_ols():
    speed = noisy_speed(PRESSURE, 120.0, 0.21, 0.05, seed=3)
    fit = fit_power_law(PRESSURE, speed)
    a, b, a_err, b_err, cov, s = closed_power_law(PRESSURE, speed)
    assert fit.a == pytest.approx(a, rel=1e-6)
    assert fit.b == pytest.approx(b, rel=1e-6)
    assert fit.a_err == pytest.approx(a_err, rel=1e-6)
    assert fit.b_err == pytest.approx(b_err, rel=1e-6)
    np.testing.assert_allclose(fit.covariance, cov, rtol=1e-6)
    assert fit.residual_std == pytest.approx(s, rel=1e-6)
    # the loss is half the RSS; the optimiser ends at the closed-form minimum
    assert fit.loss_history[-1] == pytest.approx(0.5 * s**2 * (len(PRESSURE) - 2), rel=1e-9)
    assert fit.loss_history[0] > 100 * fit.loss_history[-1]


def test_weights_match_closed_form_wls():
    speed = noisy_speed(PRESSURE, 60.0, 0.33, 0.08, seed=4)
    w = np.random.default_rng(5).uniform(0.2, 3.0, len(PRESSURE))
    w[[2, 9]] = 0.0  # left out of the fit, and of n
    fit = fit_power_law(PRESSURE, speed, w)
    keep = w > 0
    a, b, a_err, b_err, _, s = closed_power_law(PRESSURE[keep], speed[keep], w[keep])
    assert fit.n == keep.sum()
    assert (fit.a, fit.b) == (pytest.approx(a, rel=1e-6), pytest.approx(b, rel=1e-6))
    assert (fit.a_err, fit.b_err) == (pytest.approx(a_err, rel=1e-6), pytest.approx(b_err, rel=1e-6))
    assert fit.residual_std == pytest.approx(s, rel=1e-6)
    unweighted = fit_power_law(PRESSURE, speed)
    assert abs(unweighted.b - fit.b) > 1e-4  # the weights matter


@pytest.mark.parametrize("scatter", [0.5, 3.0])   # the points scatter less / more than their errors say
def test_speed_errors_weigh_and_set_the_errors_like_closed_form_wls(scatter):
    rng = np.random.default_rng(8)
    sigma = rng.uniform(0.005, 0.04, len(PRESSURE))          # relative standard errors of the speeds
    speed = 75.0 * PRESSURE**0.18 * np.exp(scatter * sigma * rng.normal(size=len(PRESSURE)))
    err = sigma * speed
    err[4] = np.nan                                            # an ensemble with one finite member: left out
    fit = fit_power_law(PRESSURE, speed, speed_err=err)
    keep = np.isfinite(err)
    design = np.column_stack([np.ones(keep.sum()), np.log(PRESSURE[keep])])
    w = 1.0 / sigma[keep] ** 2
    coef = np.linalg.solve(design.T @ (w[:, None] * design), design.T @ (w * np.log(speed[keep])))
    chi2 = np.sum(w * (np.log(speed[keep]) - design @ coef) ** 2) / (keep.sum() - 2)
    cov = max(1.0, chi2) * np.linalg.inv(design.T @ (w[:, None] * design))
    assert fit.n == keep.sum() and fit.chi2_reduced == pytest.approx(chi2, rel=1e-6)
    assert (fit.a, fit.b) == (pytest.approx(math.exp(coef[0]), rel=1e-6), pytest.approx(coef[1], rel=1e-6))
    assert fit.b_err == pytest.approx(math.sqrt(cov[1, 1]), rel=1e-6)
    assert (chi2 < 1) == (scatter < 1)                        # both branches of max(1, chi2) are exercised
    with pytest.raises(ValueError, match="weights or speed_err"):
        fit_power_law(PRESSURE, speed, np.ones(len(PRESSURE)), speed_err=err)


def test_bootstrap_close_to_analytic():
    pressure = np.geomspace(10.0, 1e4, 200)
    speed = noisy_speed(pressure, 150.0, 0.2, 0.05, seed=1)
    fit = fit_power_law(pressure, speed, bootstrap=200, seed=7)
    assert 0.5 < fit.a_boot_err / fit.a_err < 2.0
    assert 0.5 < fit.b_boot_err / fit.b_err < 2.0
    again = fit_power_law(pressure, speed, bootstrap=200, seed=7)
    assert (again.a_boot_err, again.b_boot_err) == (fit.a_boot_err, fit.b_boot_err)
    assert json.loads(json.dumps(fit.to_dict(), allow_nan=False))["b_boot_err"] == fit.b_boot_err


def test_shared_exponent_matches_lstsq_with_indicators():
    rows = kind_table(0.25, 0.22, 0.04, seed=11)
    joint = fit_power_law_by_kind(rows, shared_exponent=True)
    kinds = np.array([r["kind"] for r in rows])
    log_p = np.log([r["stable_pressure"] for r in rows])
    design = np.column_stack([kinds == "P", kinds == "S", log_p]).astype(float)
    coef, cov, s = closed_form(design, np.log([r["wave_speed"] for r in rows]))
    shared = joint.shared
    assert shared.kinds == joint.kinds == ("P", "S")
    assert shared.a["P"] == pytest.approx(math.exp(coef[0]), rel=1e-6)
    assert shared.a["S"] == pytest.approx(math.exp(coef[1]), rel=1e-6)
    assert shared.b == pytest.approx(coef[2], rel=1e-6)
    assert shared.b_err == pytest.approx(math.sqrt(cov[2, 2]), rel=1e-6)
    assert shared.a_err["S"] == pytest.approx(math.exp(coef[1]) * math.sqrt(cov[1, 1]), rel=1e-6)
    np.testing.assert_allclose(shared.covariance, cov, rtol=1e-6)
    assert shared.residual_std == pytest.approx(s, rel=1e-6) and shared.n == len(rows)
    for kind in "PS":
        sub = kinds == kind
        a, b, *_ = closed_power_law(np.exp(log_p[sub]), np.array([r["wave_speed"] for r in rows])[sub])
        assert joint.fits[kind].a == pytest.approx(a, rel=1e-6)
        assert joint.fits[kind].b == pytest.approx(b, rel=1e-6)
    assert shared.predict(100.0, "S") == pytest.approx(math.exp(coef[1]) * 100.0 ** coef[2], rel=1e-6)
    json.dumps(joint.to_dict(), allow_nan=False)


def test_exponent_difference_detected():
    joint = fit_power_law_by_kind(kind_table(0.30, 0.17, 0.01, seed=2))
    assert joint.exponent_difference == pytest.approx(0.13, abs=0.02)
    assert joint.p_value < 1e-3
    fits = joint.fits
    z = (fits["P"].b - fits["S"].b) / math.hypot(fits["P"].b_err, fits["S"].b_err)
    assert joint.z == pytest.approx(z, rel=1e-12)
    assert joint.shared is None


def test_shared_exponent_not_rejected():
    joint = fit_power_law_by_kind(kind_table(0.2, 0.2, 0.05, seed=20))
    assert joint.p_value > 0.05
    # two-sided normal tail, independently: P(|Z| > |z|) = 1 - erf(|z| / sqrt 2)
    assert joint.p_value == pytest.approx(1 - math.erf(abs(joint.z) / math.sqrt(2)), rel=1e-9)


def test_table_forms_agree():
    rows = kind_table(0.3, 0.2, 0.03, seed=5)
    columns = {key: np.array([r[key] for r in rows]) for key in rows[0]}
    structured = np.array([tuple(r.values()) for r in rows],
                          dtype=[("kind", "U1")] + [(k, float) for k in list(rows[0])[1:]])
    by_rows = fit_power_law_by_kind(rows, pressure_key="confining_pressure")
    for table in (columns, structured):
        other = fit_power_law_by_kind(table, pressure_key="confining_pressure")
        assert other.fits["S"].b == pytest.approx(by_rows.fits["S"].b, rel=1e-12)
    # P_c = 0.8 P_stable: the same exponent, the prefactor scaled by 0.8**-b
    stable = fit_power_law_by_kind(rows)
    assert by_rows.fits["P"].b == pytest.approx(stable.fits["P"].b, rel=1e-9)
    assert by_rows.fits["P"].a == pytest.approx(stable.fits["P"].a * 0.8 ** -stable.fits["P"].b, rel=1e-9)


def test_nan_speeds_dropped():
    speed = noisy_speed(PRESSURE, 120.0, 0.21, 0.05, seed=8)
    gappy, pressure = speed.copy(), PRESSURE.copy()
    gappy[[0, 5, 6]] = np.nan
    pressure[5] = np.nan  # a row with no arrival may have no pressure either
    fit = fit_power_law(pressure, gappy)
    keep = ~np.isnan(gappy)
    a, b, *_ = closed_power_law(PRESSURE[keep], speed[keep])
    assert fit.n == keep.sum()
    assert (fit.a, fit.b) == (pytest.approx(a, rel=1e-6), pytest.approx(b, rel=1e-6))


@pytest.mark.parametrize("pressure, speed, weights, match", [
    ([1.0, -2.0, 3.0], [1.0, 2.0, 3.0], None, "pressure must be positive"),
    ([1.0, np.inf, 3.0], [1.0, 2.0, 3.0], None, "pressure must be positive and finite"),
    ([1.0, 2.0, 3.0], [1.0, 0.0, 3.0], None, "speed must be positive"),
    ([1.0, 2.0, 3.0], [1.0, np.inf, 3.0], None, "speed must be positive and finite"),
    ([1.0, 2.0, 3.0], [1.0, 2.0], None, "same length"),
    ([1.0, 2.0], [1.0, 2.0], None, "at least 3 points"),
    ([1.0, 2.0, 3.0], [1.0, np.nan, 3.0], None, "at least 3 points"),
    ([1.0, 2.0, 3.0], [1.0, 2.0, 3.0], [1.0, -1.0, 1.0], "weights must be finite and >= 0"),
    ([1.0, 2.0, 3.0, 4.0], [1.0, 2.0, 3.0, 4.0], [1.0, 0.0, 1.0, 0.0], "positive weight"),
    ([1.0, 2.0, 3.0], [1.0, 2.0, 3.0], [1.0, 1.0], "weights must have the same length"),
    ([5.0, 5.0, 5.0], [1.0, 2.0, 3.0], None, "pressure must take at least 2 distinct values"),
])
def test_bad_inputs(pressure, speed, weights, match):
    with pytest.raises(ValueError, match=match):
        fit_power_law(pressure, speed, weights)


def test_bad_options_and_tables():
    with pytest.raises(ValueError, match="bootstrap"):
        fit_power_law(PRESSURE, PRESSURE, bootstrap=-1)
    with pytest.raises(ValueError, match="steps"):
        fit_power_law(PRESSURE, PRESSURE, steps=0)
    rows = kind_table(0.3, 0.2, 0.01, seed=0)
    with pytest.raises(ValueError, match="no column 'stable_pressure'"):
        fit_power_law_by_kind([{k: v for k, v in r.items() if k != "stable_pressure"} for r in rows])
    with pytest.raises(ValueError, match=r"at least 3 points.*\(kind 'S'\)"):
        fit_power_law_by_kind([r for r in rows if r["kind"] == "P"] + rows[-2:])
    with pytest.raises(ValueError, match="'kind' is empty in row 0"):
        fit_power_law_by_kind([dict(rows[0], kind=None)] + rows[1:])


def test_read_table_and_fit_table_round_trip(tmp_path):
    rows = kind_table(0.28, 0.19, 0.02, seed=9)
    rows[3]["wave_speed"] = None  # a pulse that never arrived: an empty cell
    path = tmp_path / "sweep.csv"
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=["kind", "confining_pressure", "stable_pressure", "wave_speed", "note"])
        writer.writeheader()
        for r in rows:
            writer.writerow(dict(r, wave_speed="" if r["wave_speed"] is None else repr(r["wave_speed"]),
                                 note="seed column"))
    table = read_table(path)
    assert len(table) == len(rows)
    assert table[0]["kind"] == "P" and table[0]["note"] == "seed column"
    assert math.isnan(table[3]["wave_speed"])   # a blank number reads as NaN, as in every table jaxwave reads
    assert table[4]["wave_speed"] == rows[4]["wave_speed"]  # repr round-trips floats exactly

    result = json.loads(json.dumps(fit_table(path, shared_exponent=True), allow_nan=False))
    assert result["by"] == "kind" and result["n_rows"] == len(rows)
    kept = [r for r in rows if r["wave_speed"] is not None]
    for kind in "PS":
        sub = [r for r in kept if r["kind"] == kind]
        a, b, _, b_err, _, _ = closed_power_law(np.array([r["stable_pressure"] for r in sub]),
                                                np.array([r["wave_speed"] for r in sub]))
        got = result["fit"]["fits"][kind]
        assert got["n"] == len(sub)
        assert (got["a"], got["b"]) == (pytest.approx(a, rel=1e-6), pytest.approx(b, rel=1e-6))
        assert got["b_err"] == pytest.approx(b_err, rel=1e-6)
    assert result["fit"]["p_value"] < 1e-3
    assert result["fit"]["shared"]["n"] == len(kept)

    overall = fit_table(path, by=None, pressure_key="confining_pressure")["fit"]
    a, b, *_ = closed_power_law(np.array([r["confining_pressure"] for r in kept]),
                                np.array([r["wave_speed"] for r in kept]))
    assert overall["n"] == len(kept)
    assert (overall["a"], overall["b"]) == (pytest.approx(a, rel=1e-6), pytest.approx(b, rel=1e-6))
    with pytest.raises(ValueError, match="no column 'speed'"):
        fit_table(path, speed_key="speed")


@pytest.mark.slow
def test_traced_fit_matches_and_differentiates_like_the_closed_form():
    import jax
    import jax.numpy as jnp

    from inverse import fit_power_law_traced
    p = np.array([100.0, 1e3, 1e4, 5e4])
    v = 20 * p**0.19 * np.array([1.01, 0.99, 1.0, 1.02])
    a, b = fit_power_law_traced(p, v)
    fit = fit_power_law(p, v)
    assert float(a) == pytest.approx(fit.a, rel=1e-9) and float(b) == pytest.approx(fit.b, rel=1e-9)
    # least squares in log space: db/dv_k = (ln p_k - mean ln p) / (S_xx v_k)
    x = np.log(p) - np.log(p).mean()
    exact = x / np.sum(x**2) / v
    np.testing.assert_allclose(jax.jacfwd(lambda s: fit_power_law_traced(p, s)[1])(jnp.asarray(v)), exact,
                               rtol=1e-8)
