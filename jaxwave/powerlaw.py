"""Power-law fits of wave speed against pressure, v = a * P**b.

Units: pressure P in Pa, speed v in m/s, so ``a`` is in m/s / Pa**b and ``b``
is dimensionless.

Method: the law is linear in log space, ln v = ln a + b ln P, so the fit
minimises the (weighted) squared log residuals

    L(ln a, b) = 1/2 * sum_i w_i (ln v_i - ln a - b ln P_i)**2

by gradient-based optimisation: optax L-BFGS with a zoom line search on the
parameters (c, b) of ln v = c + b (ln P - m), where m is the weighted mean of
ln P (this centring makes the Hessian nearly diagonal), then Newton steps with
the exact Hessian that polish the optimum to machine precision. The estimate
is the weighted log-log least-squares one. Standard errors come from the
curvature: Cov(ln a, b) = s**2 H**-1, with H the Hessian of L at the optimum
and s**2 = sum_i w_i r_i**2 / (n - 2) the residual variance; a_err = a *
se(ln a) (delta method). Residuals are in ln v, i.e. fractional scatter.

With measured standard errors of the speeds (``speed_err``, e.g. an
ensemble's), w_i = (v_i / sigma_i)**2, the inverse variance of ln v_i, and
s**2 = max(1, chi2 / (n - 2)): the parameter errors are the ones the speeds'
own errors imply, inflated by the reduced chi-square when the points scatter
about the law more than their errors allow (never shrunk below them).

The same machinery fits P and S waves with one shared exponent and a
prefactor per kind (design columns: one indicator per kind and ln P), and
tests whether the separately fitted exponents differ (z test).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
import optax

from .tables import NAMED, SETTINGS, check_unique, read_table, row_key, setting_text

__all__ = ["JointPowerLawFit", "PowerLawFit", "SharedExponentFit", "fit_power_law", "fit_power_law_by_kind",
           "fit_table", "read_table"]

STEPS = 25  # L-BFGS iterations; a 2- or 3-parameter quadratic converges in well under 10
NEWTON_STEPS = 2
MIN_ROWS = 32  # smallest padded problem size (see _padded)


def _number(x):
    """A plain float, or None where ``x`` is None or not finite (JSON has no NaN)."""
    return None if x is None or not math.isfinite(x) else float(x)


@dataclass(frozen=True, eq=False)
class PowerLawFit:
    """v = a * P**b (P in Pa, v in m/s), fitted in log space.

    a: m/s / Pa**b; b: dimensionless; a_err, b_err: standard errors from the
    curvature (a_err by the delta method); a_boot_err, b_boot_err: bootstrap
    standard deviations (None unless ``bootstrap > 0``); n: points used;
    residual_std: s, the (weighted) scatter of ln v, dimensionless;
    covariance: 2x2 for (ln a, b); loss_history: the loss at each L-BFGS
    iterate, then after each Newton step.
    """

    a: float
    b: float
    a_err: float
    b_err: float
    n: int
    residual_std: float
    covariance: np.ndarray
    loss_history: list
    a_boot_err: float | None = None
    b_boot_err: float | None = None
    chi2_reduced: float | None = None

    def predict(self, pressure):
        """Speed in m/s at ``pressure`` in Pa."""
        return self.a * np.asarray(pressure, float) ** self.b

    def to_dict(self) -> dict:
        """Plain floats, ints, lists and None (JSON-ready)."""
        return {"a": _number(self.a), "b": _number(self.b), "a_err": _number(self.a_err),
                "b_err": _number(self.b_err), "a_boot_err": _number(self.a_boot_err),
                "b_boot_err": _number(self.b_boot_err), "n": self.n, "residual_std": _number(self.residual_std),
                "chi2_reduced": _number(self.chi2_reduced),
                "covariance": [[_number(c) for c in row] for row in self.covariance],
                "loss_history": [_number(x) for x in self.loss_history]}


@dataclass(frozen=True, eq=False)
class SharedExponentFit:
    """v = a[kind] * P**b with one exponent for every kind (units as :class:`PowerLawFit`).

    a, a_err: dicts kind -> prefactor and its standard error; covariance: for
    (ln a[kind] in ``kinds`` order, b); n: points used over all kinds.
    """

    kinds: tuple
    a: dict
    a_err: dict
    b: float
    b_err: float
    n: int
    residual_std: float
    covariance: np.ndarray
    loss_history: list

    def predict(self, pressure, kind):
        """Speed in m/s of ``kind`` at ``pressure`` in Pa."""
        return self.a[kind] * np.asarray(pressure, float) ** self.b

    def to_dict(self) -> dict:
        """Plain floats, ints, lists and None (JSON-ready)."""
        return {"kinds": list(self.kinds), "a": {k: _number(v) for k, v in self.a.items()},
                "a_err": {k: _number(v) for k, v in self.a_err.items()}, "b": _number(self.b),
                "b_err": _number(self.b_err), "n": self.n, "residual_std": _number(self.residual_std),
                "covariance": [[_number(c) for c in row] for row in self.covariance],
                "loss_history": [_number(x) for x in self.loss_history]}


@dataclass(frozen=True, eq=False)
class JointPowerLawFit:
    """Per-kind power laws, optionally a shared-exponent fit, and whether the exponents differ.

    fits: kind -> :class:`PowerLawFit`; shared: :class:`SharedExponentFit` or
    None; with exactly two kinds (sorted, so P then S), exponent_difference =
    b[kinds[0]] - b[kinds[1]], its standard error sqrt(se0**2 + se1**2), the
    z statistic and the two-sided normal p-value; otherwise these are None.
    """

    kinds: tuple
    fits: dict
    shared: SharedExponentFit | None
    exponent_difference: float | None
    exponent_difference_err: float | None
    z: float | None
    p_value: float | None

    def to_dict(self) -> dict:
        """Plain floats, ints, lists, dicts and None (JSON-ready)."""
        return {"kinds": list(self.kinds), "fits": {k: fit.to_dict() for k, fit in self.fits.items()},
                "shared": None if self.shared is None else self.shared.to_dict(),
                "exponent_difference": _number(self.exponent_difference),
                "exponent_difference_err": _number(self.exponent_difference_err),
                "z": _number(self.z), "p_value": _number(self.p_value)}


def _solve(design, y, w, steps, learning_rate):
    """Minimise 1/2 sum w (y - design @ theta)**2: L-BFGS, then Newton steps.

    Returns theta, the Hessian at theta and the loss at each iterate.
    """
    def loss(theta):
        return 0.5 * jnp.sum(w * (y - design @ theta) ** 2)

    opt = optax.lbfgs(learning_rate=learning_rate)
    value_and_grad = optax.value_and_grad_from_state(loss)

    def lbfgs_step(carry, _):
        theta, state = carry
        value, grad = value_and_grad(theta, state=state)
        updates, state = opt.update(grad, state, theta, value=value, grad=grad, value_fn=loss)
        return (optax.apply_updates(theta, updates), state), value

    theta = jnp.zeros(design.shape[1])
    (theta, _), history = jax.lax.scan(lbfgs_step, (theta, opt.init(theta)), length=steps)
    hessian = jax.hessian(loss)(theta)

    def newton_step(theta, _):
        theta = theta - jnp.linalg.solve(hessian, jax.grad(loss)(theta))
        return theta, loss(theta)

    theta, polish = jax.lax.scan(newton_step, theta, length=NEWTON_STEPS)
    return theta, hessian, jnp.concatenate([history, polish])


_solve_one = jax.jit(_solve, static_argnames=("steps", "learning_rate"))


def _padded(design, y, w):
    """Zero-weight rows appended up to a power of two (>= 32), so jit compiles once per size class."""
    extra = max(MIN_ROWS, 1 << (len(y) - 1).bit_length()) - len(y)
    return (jnp.asarray(np.pad(design, [(0, extra), (0, 0)])), jnp.asarray(np.pad(y, (0, extra))),
            jnp.asarray(np.pad(w, (0, extra))))


def _design(log_p, group, n_groups, w):
    """Columns [indicator of each group, ln P centred on its group's weighted mean].

    Also returns T with (ln a_0, ..., ln a_{g-1}, b) = T @ theta.
    """
    indicators = np.eye(n_groups)[group]
    centre = (indicators * w[:, None]).T @ log_p / (indicators.T @ w)
    design = np.column_stack([indicators, log_p - centre[group]])
    to_physical = np.eye(n_groups + 1)
    to_physical[:n_groups, -1] = -centre
    return design, to_physical


def _fit(log_p, log_v, w, group, n_groups, steps, learning_rate, known_errors: bool = False):
    """Weighted log-log fit; (ln a_k..., b), their covariance, s, loss history, design and T.
    ``known_errors``: w are inverse variances, so the covariance uses max(1, s**2)."""
    if not (isinstance(steps, int) and steps >= 1):
        raise ValueError(f"steps must be a positive integer, got {steps!r}")
    design, to_physical = _design(log_p, group, n_groups, w)
    theta, hessian, history = _solve_one(*_padded(design, log_v, w), steps=steps, learning_rate=learning_rate)
    theta, hessian = np.asarray(theta), np.asarray(hessian)
    residual = log_v - design @ theta
    variance = float(np.sum(w * residual**2)) / (len(log_v) - design.shape[1])
    scale = max(1.0, variance) if known_errors else variance
    covariance = to_physical @ (scale * np.linalg.inv(hessian)) @ to_physical.T
    return (to_physical @ theta, covariance, math.sqrt(variance), [float(x) for x in np.asarray(history)],
            design, to_physical)


def _clean(pressure, speed, weights, name=""):
    """Validated float arrays (P, v, w): NaN speeds and zero weights dropped with their rows."""
    where = f" ({name})" if name else ""
    pressure = np.asarray(pressure, float)
    speed = np.asarray(speed, float)
    if pressure.ndim != 1 or speed.ndim != 1:
        raise ValueError(f"pressure and speed must be 1-D{where}")
    if len(pressure) != len(speed):
        raise ValueError(f"pressure and speed must have the same length{where}, got {len(pressure)} and {len(speed)}")
    weights = np.ones_like(speed) if weights is None else np.asarray(weights, float)
    if weights.shape != speed.shape:
        raise ValueError(f"weights must have the same length as speed{where}, got {weights.shape} and {speed.shape}")
    if not np.all(np.isfinite(weights) & (weights >= 0)):
        raise ValueError(f"weights must be finite and >= 0{where}")
    keep = ~np.isnan(speed) & ~np.isnan(pressure) & (weights > 0)   # a pulse that reached too few bins
    pressure, speed, weights = pressure[keep], speed[keep], weights[keep]
    if not np.all(np.isfinite(speed) & (speed > 0)):
        raise ValueError(f"speed must be positive and finite (m/s, NaN rows are dropped){where}")
    if not np.all(np.isfinite(pressure) & (pressure > 0)):
        raise ValueError(f"pressure must be positive and finite (Pa, NaN rows are dropped){where}")
    if len(speed) < 3:
        raise ValueError(f"need at least 3 points with finite speed and positive weight{where}, got {len(speed)}")
    if np.ptp(pressure) == 0:
        raise ValueError(f"pressure must take at least 2 distinct values{where}")
    return pressure, speed, weights


def fit_power_law(pressure, speed, weights=None, *, speed_err=None, bootstrap: int = 0, seed: int = 0,
                  steps: int = STEPS, learning_rate: float | None = None) -> PowerLawFit:
    """Fit v = a * P**b to speeds ``speed`` (m/s) at pressures ``pressure`` (Pa).

    Args:
      weights: non-negative per-point weights on the squared log residuals
        (None: all 1); points with weight 0 are left out.
      speed_err: standard errors of the speeds, m/s (e.g. an ensemble's),
        instead of ``weights``: w = (v / err)**2, and the errors of a and b
        follow from them (module docstring); points whose error is not a
        finite number > 0 are left out.
      bootstrap: number of resamples of (P, v, w) pairs for a_boot_err and
        b_boot_err (0: none); drawn with ``numpy.random.default_rng(seed)``.
        Degenerate resamples (one distinct pressure) are skipped.
      steps: L-BFGS iterations before the Newton polish.
      learning_rate: optional fixed scale on the L-BFGS step (None: the zoom
        line search alone sets it).

    Points whose speed is NaN (no arrival) are dropped with their pressures
    before the checks; at least 3 points must remain.
    """
    if not (isinstance(bootstrap, int) and bootstrap >= 0):
        raise ValueError(f"bootstrap must be an integer >= 0, got {bootstrap!r}")
    if speed_err is not None:
        if weights is not None:
            raise ValueError("give weights or speed_err, not both")
        weights = inverse_variance_weights(speed, speed_err)
    pressure, speed, weights = _clean(pressure, speed, weights)
    log_p, log_v = np.log(pressure), np.log(speed)
    group = np.zeros(len(log_p), int)
    (log_a, b), covariance, s, history, design, to_physical = _fit(log_p, log_v, weights, group, 1, steps,
                                                                   learning_rate, speed_err is not None)
    a = math.exp(log_a)
    a_boot_err = b_boot_err = None
    if bootstrap:
        rows = np.random.default_rng(seed).integers(0, len(log_v), (bootstrap, len(log_v)))
        theta = [_solve_one(*_padded(design[r], log_v[r], weights[r]), steps=steps, learning_rate=learning_rate)[0]
                 for r in rows]
        params = np.asarray(theta) @ to_physical.T
        params = params[np.all(np.isfinite(params), axis=1) & (np.ptp(log_p[rows], axis=1) > 0)]
        a_boot_err = float(np.std(np.exp(params[:, 0]), ddof=1))
        b_boot_err = float(np.std(params[:, 1], ddof=1))
    return PowerLawFit(a=a, b=float(b), a_err=a * math.sqrt(covariance[0, 0]), b_err=math.sqrt(covariance[1, 1]),
                       n=len(log_v), residual_std=s, covariance=covariance, loss_history=history,
                       a_boot_err=a_boot_err, b_boot_err=b_boot_err,
                       chi2_reduced=s**2 if speed_err is not None else None)


def inverse_variance_weights(speed, speed_err) -> np.ndarray:
    """(n,) weights (v / err)**2 of ln v; 0 where ``speed_err`` (m/s) is not a finite number > 0."""
    speed, speed_err = np.asarray(speed, float), np.asarray(
        [np.nan if e is None else e for e in np.atleast_1d(speed_err)], float)
    if speed_err.shape != speed.shape:
        raise ValueError(f"speed_err must have the same length as speed, got {speed_err.shape} and {speed.shape}")
    usable = np.isfinite(speed_err) & (speed_err > 0) & np.isfinite(speed)
    return np.where(usable, (np.where(usable, speed, 1.0) / np.where(usable, speed_err, 1.0)) ** 2, 0.0)


def fit_power_law_traced(pressure, speed, steps: int = STEPS):
    """(a, b) of v = a P^b as traced jax scalars: the same optax solve as
    :func:`fit_power_law` (no NaN removal, no errors), written in jax so
    that derivatives flow from simulated speeds (or pressures) into the law."""
    log_p, log_v = jnp.log(jnp.asarray(pressure)), jnp.log(jnp.asarray(speed))
    centre = jnp.mean(log_p)
    design = jnp.stack([jnp.ones_like(log_p), log_p - centre], -1)
    theta, _, _ = _solve(design, log_v, jnp.ones_like(log_v), steps, None)
    return jnp.exp(theta[0] - theta[1] * centre), theta[1]


def _column(table, key, numeric=True):
    """One column of a list of dicts, a numpy structured array or a dict of arrays; None -> NaN."""
    if isinstance(table, np.ndarray):
        present = key in (table.dtype.names or ())
        values = table[key] if present else None
    elif isinstance(table, dict):
        present = key in table
        values = table.get(key)
    else:
        present = any(key in row for row in table)
        values = [row.get(key) for row in table]
    if not present:
        raise ValueError(f"table has no column {key!r}")
    if not numeric:
        return list(values)
    try:
        return np.array([np.nan if v is None else v for v in values], dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"column {key!r} must be numeric") from None


def _kinds(table, kind_key):
    """The kind of each row as a str; empty or missing kinds are an error."""
    kinds = []
    for i, k in enumerate(_column(table, kind_key, numeric=False)):
        if k is None or (isinstance(k, float) and math.isnan(k)) or str(k) == "":
            raise ValueError(f"column {kind_key!r} is empty in row {i}")
        kinds.append(k.decode() if isinstance(k, bytes) else str(k))
    return np.array(kinds, dtype=object)


def fit_power_law_by_kind(table, shared_exponent: bool = False, *, pressure_key: str = "stable_pressure",
                          speed_key: str = "wave_speed", kind_key: str = "kind", speed_err_key: str | None = None,
                          **kw) -> JointPowerLawFit:
    """Fit v = a * P**b to each kind ('P', 'S') of a table of pulses.

    Args:
      table: a list of dicts (e.g. ``PulseResult.summary()`` records or
        :func:`read_table` rows), a numpy structured array or a dict of arrays.
      shared_exponent: also fit one b with a prefactor per kind.
      pressure_key: the pressure column, Pa ("stable_pressure" or
        "confining_pressure"); speed_key: the speed column, m/s.
      kind_key: the column that groups the rows.
      speed_err_key: a column of the speeds' standard errors, m/s (e.g.
        ``wave_speed_fit_error`` of an ensemble table): the fits weigh by
        them (``speed_err`` of :func:`fit_power_law`).
      kw: passed to :func:`fit_power_law` for the per-kind fits (bootstrap,
        seed, steps, learning_rate); steps and learning_rate also drive the
        shared fit.
    """
    kinds_of_rows = _kinds(table, kind_key)
    pressure, speed = _column(table, pressure_key), _column(table, speed_key)
    errors = None if speed_err_key is None else _column(table, speed_err_key)
    kinds = tuple(sorted(set(kinds_of_rows)))
    fits, cleaned = {}, {}
    for kind in kinds:
        rows = kinds_of_rows == kind
        err = None if errors is None else errors[rows]
        weights = None if err is None else inverse_variance_weights(speed[rows], err)
        cleaned[kind] = _clean(pressure[rows], speed[rows], weights, name=f"{kind_key} {kind!r}")
        fits[kind] = fit_power_law(pressure[rows], speed[rows], speed_err=err, **kw)
    shared = None
    if shared_exponent:
        group = np.concatenate([np.full(len(cleaned[k][0]), i) for i, k in enumerate(kinds)])
        log_p = np.log(np.concatenate([cleaned[k][0] for k in kinds]))
        log_v = np.log(np.concatenate([cleaned[k][1] for k in kinds]))
        weights = np.concatenate([cleaned[k][2] for k in kinds])
        params, covariance, s, history, _, _ = _fit(log_p, log_v, weights, group, len(kinds),
                                                    kw.get("steps", STEPS), kw.get("learning_rate"),
                                                    errors is not None)
        a = {k: math.exp(params[i]) for i, k in enumerate(kinds)}
        shared = SharedExponentFit(kinds=kinds, a=a, a_err={k: a[k] * math.sqrt(covariance[i, i])
                                                            for i, k in enumerate(kinds)},
                                   b=float(params[-1]), b_err=math.sqrt(covariance[-1, -1]), n=len(log_v),
                                   residual_std=s, covariance=covariance, loss_history=history)
    difference = difference_err = z = p_value = None
    if len(kinds) == 2:
        first, second = fits[kinds[0]], fits[kinds[1]]
        difference = first.b - second.b
        difference_err = math.hypot(first.b_err, second.b_err)
        if difference_err > 0:
            z = difference / difference_err
        else:  # noiseless fits
            z = math.copysign(math.inf, difference) if difference else math.nan
        p_value = math.erfc(abs(z) / math.sqrt(2))
    return JointPowerLawFit(kinds=kinds, fits=fits, shared=shared, exponent_difference=difference,
                            exponent_difference_err=difference_err, z=z, p_value=p_value)


def fit_table(path, by: str | list | None = "kind", *, pressure_key: str = "stable_pressure",
              speed_key: str = "wave_speed", shared_exponent: bool = False, speed_err_key: str | None = None,
              **kw) -> dict:
    """Fit the CSV table at ``path`` (read by :func:`jaxwave.tables.read_table`);
    a JSON-ready dict. A table that holds a pulse twice is refused
    (:func:`jaxwave.tables.check_unique`), and so is one that holds rows of
    one pulse (column, member, kind, amplitude) made with different settings
    (another ``duration``), unless ``by`` separates them.

    by: the column to fit separately ("kind": P and S, with the exponent
    test), several (a list, or comma-separated: "kind,duration" fits each
    combination, named "P duration=0.004"), or None for one fit over all
    rows. speed_err_key: a column of the speeds' standard errors (weights;
    see :func:`fit_power_law`). kw go to :func:`fit_power_law`.
    """
    rows = read_table(path)
    check_unique(path, rows)
    columns = [] if by is None else by.split(",") if isinstance(by, str) else list(by)
    for key in columns:
        _kinds(rows, key)
    _check_one_setting_per_pulse(path, rows, columns)
    if not columns:
        if shared_exponent:
            raise ValueError("shared_exponent needs by (e.g. by='kind')")
        err = None if speed_err_key is None else _column(rows, speed_err_key)
        fit = fit_power_law(_column(rows, pressure_key), _column(rows, speed_key), speed_err=err, **kw).to_dict()
    else:
        key = columns[0] if len(columns) == 1 else GROUP
        grouped = rows if len(columns) == 1 else [{**row, GROUP: _group_name(row, columns)} for row in rows]
        fit = fit_power_law_by_kind(grouped, shared_exponent, pressure_key=pressure_key, speed_key=speed_key,
                                    kind_key=key, speed_err_key=speed_err_key, **kw).to_dict()
    return {"table": str(path), "by": columns[0] if len(columns) == 1 else columns or None,
            "pressure_key": pressure_key, "speed_key": speed_key, "speed_err_key": speed_err_key,
            "n_rows": len(rows), "fit": fit}


GROUP = "group"                              # the column of a fit's group, when ``by`` names several
PULSE = ("column", "member", "kind", "amplitude")


def _group_name(row: dict, columns: list) -> str:
    """A row's group when fitting by several ``columns``: "P duration=0.004"."""
    return " ".join([setting_text(columns[0], row[columns[0]])]
                    + [f"{k}={setting_text(k, row[k])}" for k in columns[1:]])


def _check_one_setting_per_pulse(path, rows: list[dict], by: list) -> None:
    """Refuse (ValueError) a table in which one pulse (its column, member,
    kind and amplitude) has rows made with different settings that the fit
    would mix: rows that differ in a column of ``by`` are fitted apart."""
    header = rows[0] if rows else {}
    if not set(NAMED) <= set(header):
        return
    keys = tuple(k for k in PULSE if k in header) + tuple(k for k in by if k not in PULSE)
    first = {}
    for number, row in enumerate(rows, start=1):
        earlier = first.setdefault(row_key(row, keys), number)
        if earlier == number:
            continue
        other = rows[earlier - 1]
        differ = [k for k in SETTINGS if k in header and setting_text(k, row[k]) != setting_text(k, other[k])]
        values = ", ".join(f"{k} {setting_text(k, other[k]) or 'blank'} and {setting_text(k, row[k]) or 'blank'}"
                           for k in differ)
        member = f", member {setting_text('member', row['member']) or 0}" if "member" in header else ""
        apart = list(by) + differ
        raise ValueError(f"{path}: rows {earlier} and {number} are one pulse ({row['column']}{member}, "
                         f"{row['kind']}, amplitude {float(row['amplitude']):g}) made with different settings "
                         f"({values}): one fit would mix them; fit each setting apart with by={apart!r} "
                         f"(`jaxwave fit --by {','.join(apart)}`), or fit a table of one setting")
