"""How strongly candidate observables of a pulse depend on friction and stiffness.

For one pulse on one column, :func:`sensitivity` gives each observable of
``OBSERVABLES`` and its derivatives d obs / d ln mu and d obs / d ln E at
the material, by forward mode through the traced run
(:mod:`jaxwave.differentiable`, :func:`jaxwave.slopes.jacobian`): one pass
carrying both tangents, nothing stored along the run.
:func:`central_differences` gives the same slopes from forward runs on
either side, the trend's slope where forward mode's
point derivative is not. Over an ensemble, :func:`spread` gives each
observable's packing-to-packing standard deviation (forward runs), and
:func:`packings_needed` how many packings a measurement of one observable
needs for the 95 % interval of mu to lie within a factor 1 +- ``tolerance``
of it: the standard error of ln mu from n packings is
sd / |d obs / d ln mu| / sqrt(n).

The observables (:func:`observables_of`), from the bins of one run:

* ``speed_bed``: m/s, fitted over every reached bin;
* ``speed_top``: m/s, fitted over the bins whose centres lie within ``top``
  m of the bed's top (NaN with fewer than 3 reached);
* ``rotational_share``: the bed's rotational KE over its total KE, both
  summed over the bins and the records;
* ``energy_decay``: 1/m, minus the slope of ln(peak bin KE) against depth
  below the top, over the reached bins below the top bins;
* ``vy_over_vx``: the median over the reached bins below the top bins of
  peak |v_y| / peak |v_x| (:attr:`jaxwave.pulse.PulseResult.vy_over_vx`);
* ``induced_pressure``: Pa, the mean peak rise of sigma_yy over the
  reached bins of the measurement window, else the reached bins below the
  top two (:attr:`jaxwave.pulse.PulseResult.induced_pressure`).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from .material import Material
from .slopes import jacobian
from .pulse import TOP_BINS, WINDOW
from .wavespeed import bin_centres, speed_fit

OBSERVABLES = ("speed_bed", "speed_top", "rotational_share", "energy_decay", "vy_over_vx", "induced_pressure")
TOP = 0.3               # m: the depth of the top section of speed_top
Z95 = 1.959963984540054  # the two-sided 95 % normal quantile


def _slope(x, y, ok):
    """Least-squares slope of ``y`` on ``x`` over ``ok`` (NaN with fewer than 3 points)."""
    n = jnp.sum(ok)
    x_mean = jnp.sum(jnp.where(ok, x, 0.0)) / n
    y_mean = jnp.sum(jnp.where(ok, y, 0.0)) / n
    cov = jnp.sum(jnp.where(ok, (x - x_mean) * (y - y_mean), 0.0))
    var = jnp.sum(jnp.where(ok, (x - x_mean) ** 2, 0.0))
    return jnp.where(n >= 3, cov / jnp.where(var > 0, var, 1.0), jnp.nan)


def _induced_pressure(stress, reached):
    """Pa: the mean peak rise of ``stress`` (T, n_bins) over the reached bins
    of ``WINDOW``, else over the reached bins below the top two."""
    n_bins = stress.shape[1]
    number = jnp.arange(1, n_bins + 1)
    window = reached & (number >= WINDOW[0]) & (number <= WINDOW[1])
    window = jnp.where(jnp.any(window), window, reached & (number <= n_bins - 2))
    rise = jnp.max(stress, 0) - stress[0]
    count = jnp.sum(window)
    return jnp.where(count > 0, jnp.sum(jnp.where(window, rise, 0.0)) / jnp.maximum(count, 1), jnp.nan)


def observables_of(bins, arrivals, bed_height: float, top: float = TOP):
    """(len(OBSERVABLES),) the observables (module docstring) of one run's
    ``bins`` (:class:`~jaxwave.engine.observers.Bins`, each (T, n_bins, ...))
    and its ``arrivals`` (n_bins,) s (NaN: not reached); ``bed_height`` m.
    numpy or traced arrays."""
    tke, rke = jnp.asarray(bins.tke), jnp.asarray(bins.rke)
    n_bins = tke.shape[1]
    arrivals = jnp.asarray(arrivals)
    reached = jax.lax.stop_gradient(~jnp.isnan(arrivals))
    centres = bin_centres(n_bins, bed_height)
    in_top = jnp.asarray(centres > bed_height - top)
    below = jnp.arange(n_bins) < n_bins - TOP_BINS
    speed_top = speed_fit(jnp.where(in_top, arrivals, jnp.nan), bed_height)
    share = jnp.sum(rke) / jnp.sum(tke + rke)
    peak = jnp.max(tke + rke, 0)
    usable = reached & below & (peak > 0)
    decay = -_slope(bed_height - centres, jnp.log(jnp.where(usable, peak, 1.0)), usable)
    envelope = jnp.max(jnp.asarray(bins.vmax), 0)
    ratio = envelope[:, 1] / jnp.where(envelope[:, 0] > 0, envelope[:, 0], jnp.inf)
    ratio = jnp.where(envelope[:, 0] > 0, ratio, jnp.inf)
    vy_over_vx = jnp.nanmedian(jnp.where(reached & below, ratio, jnp.nan))
    return jnp.stack([speed_fit(arrivals, bed_height), speed_top, share, decay, vy_over_vx,
                      _induced_pressure(jnp.asarray(bins.stress), reached)])


def _check_frictional(material: Material) -> None:
    """Raise unless ``material`` is frictional with mu > 0 (slopes in ln mu need one)."""
    if not material.frictional or not float(material.friction) > 0:
        raise ValueError(f"material.friction must be > 0 (a frictional material: derivatives in ln mu), "
                         f"got {material.friction}")


def sensitivity(column, kind: str, amplitude: float, *, material: Material, top: float = TOP, arrival: str = "soft",
                **pulse_options) -> dict:
    """{observable: (value, d obs / d ln mu, d obs / d ln E)} of the pulse
    ``jaxwave.pulse(column, kind, amplitude, **pulse_options)`` at
    ``material`` (frictional: mu > 0), by forward mode (module docstring);
    ``arrival`` as :func:`jaxwave.differentiable.differentiable_pulse`.
    NaN where the traced run failed."""
    from .differentiable import differentiable_pulse
    _check_frictional(material)
    program = differentiable_pulse(column, kind, amplitude, material=material, arrival=arrival, **pulse_options)
    height = program.reference.bed_height

    def observe(z):
        m = dataclasses.replace(material, friction=jnp.exp(z[0]), youngs_modulus=jnp.exp(z[1]))
        bins, failed = program.bins(m)
        values = observables_of(bins, program.arrivals_of(bins, m), height, top)
        return jnp.where(failed, jnp.nan, values)

    jac, values = jacobian(observe, _log_mu_e(material))
    return {name: (float(v), float(a), float(b)) for name, v, (a, b) in zip(OBSERVABLES, values, np.asarray(jac))}


def _log_mu_e(material: Material):
    """(2,) ln mu, ln E: the coordinates of the slopes."""
    return jnp.log(jnp.asarray([float(material.friction), float(material.youngs_modulus)]))


def _observed(column, kind: str, amplitude: float, material: Material, top: float, method: str,
              **pulse_options) -> np.ndarray:
    """(len(OBSERVABLES),) the observables of one forward run of ``jaxwave.pulse``."""
    from .pulse import pulse
    res = pulse(column, kind, amplitude, material=material, progress=False, **pulse_options)
    return np.asarray(observables_of(res.bins, res.arrival_times(method), res.bed_height, top))


def spread(columns, kind: str, amplitude: float, *, material: Material, top: float = TOP, method: str = "soft",
           **pulse_options) -> dict:
    """{observable: (mean, sd)} over the packings ``columns`` (forward
    runs of ``jaxwave.pulse``, timed by ``method``: "soft" and "momentum"
    time as :func:`sensitivity`'s arrivals of the same names; sd with ddof 1)."""
    if len(columns) < 2:
        raise ValueError(f"a spread needs at least 2 packings, got {len(columns)}")
    values = np.stack([_observed(c, kind, amplitude, material, top, method, **pulse_options) for c in columns])
    return {name: (float(np.mean(v)), float(np.std(v, ddof=1))) for name, v in zip(OBSERVABLES, values.T)}


def central_differences(column, kind: str, amplitude: float, *, material: Material, step: float = 0.05,
                        top: float = TOP, method: str = "soft", **pulse_options) -> dict:
    """{observable: (d obs / d ln mu, d obs / d ln E)} by central differences
    of four forward runs, at mu e^(+-step) and E e^(+-step), timed as
    :func:`spread`. Where contacts start or stop slipping as mu changes, the
    observable moves in small steps that a point derivative (forward mode)
    does not see; a difference over ``step`` gives the trend's slope."""
    if not 0 < step < 1:
        raise ValueError(f"step must be in (0, 1) (in ln mu and ln E), got {step}")
    _check_frictional(material)

    def observed(z):
        m = dataclasses.replace(material, friction=math.exp(z[0]), youngs_modulus=math.exp(z[1]))
        return _observed(column, kind, amplitude, m, top, method, **pulse_options)

    jac, _ = jacobian(observed, _log_mu_e(material), step, value=False)
    return {name: (float(a), float(b)) for name, (a, b) in zip(OBSERVABLES, jac)}


def packings_needed(slope: float, sd: float, tolerance: float = 0.2, z: float = Z95) -> float:
    """Packings for the ``z``-sigma interval of mu to lie within a factor
    1 +- ``tolerance``: (z sd / (|slope| ln(1 + tolerance)))^2 rounded up;
    ``slope`` is d obs / d ln mu, ``sd`` the packing-to-packing sd (inf
    where the slope is 0 or not finite)."""
    if not 0 < tolerance < 1:
        raise ValueError(f"tolerance must be in (0, 1), got {tolerance}")
    if not np.isfinite(slope) or slope == 0 or not np.isfinite(sd):
        return math.inf
    return float(max(1, math.ceil((z * sd / (abs(slope) * math.log1p(tolerance))) ** 2)))


def sensitivity_rows(label: str, derivatives: dict, spreads: dict, tolerance: float = 0.2,
                     differences: dict | None = None) -> list[dict]:
    """One table row per observable of one pulse (``label``, e.g. "P 1 mm
    1 kPa"): value, d/d ln mu and d/d ln E by forward mode (``derivatives``,
    from :func:`sensitivity`) and by central differences (``differences``,
    from :func:`central_differences`; NaN without), packing sd and packings
    needed, from the central difference where there is one."""
    rows = []
    for name in OBSERVABLES:
        value, d_mu, d_e = derivatives[name]
        cd_mu, cd_e = differences[name] if differences is not None else (math.nan, math.nan)
        sd = spreads[name][1]
        rows.append(dict(pulse=label, observable=name, value=value, d_ln_mu=d_mu, d_ln_e=d_e,
                         d_ln_mu_cd=cd_mu, d_ln_e_cd=cd_e, sd=sd, tolerance=tolerance,
                         packings=packings_needed(d_mu if differences is None else cd_mu, sd, tolerance)))
    return rows


def sensitivity_markdown(rows: list[dict]) -> str:
    """The rows of :func:`sensitivity_rows` as a Markdown table."""
    tolerance = rows[0]["tolerance"] if rows else 0.2
    lines = ["| pulse | observable | value | d/d ln μ: forward mode | central difference | d/d ln E: forward mode | "
             f"central difference | packing sd | packings for ±{tolerance:.0%} on μ |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        n = "∞" if not np.isfinite(r["packings"]) else f"{r['packings']:.0f}"
        cells = [r[k] for k in ("value", "d_ln_mu", "d_ln_mu_cd", "d_ln_e", "d_ln_e_cd", "sd")]
        cells = ["—" if not np.isfinite(float(c)) else (f"{c:.4g}" if i == 0 else f"{c:.3g}")
                 for i, c in enumerate(cells)]
        lines.append(f"| {r['pulse']} | {r['observable']} | " + " | ".join(cells) + f" | {n} |")
    return "\n".join(lines) + "\n"
