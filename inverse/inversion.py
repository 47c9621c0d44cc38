"""``invert_material``: recover material parameters from measured wave speeds,
per-bin arrival times or other observables of a pulse, by optimisation
through the simulator.

Each target is one (column, kind, amplitude) condition with a measured
``wave_speed`` (m/s), ``arrival_times`` (n_bins,) s and/or ``observables``
(any of :data:`jaxwave.sensitivity.OBSERVABLES`). The loss is the mean of
r^2 over all residuals: one per speed target, r = ln v - ln v*; n_bins per
arrival-time target, r = (t - t*) / mean(t*), zero in a bin that either run
did not reach; one per observable, r = (o - o*) / |o*|,

minimised (:mod:`inverse.minimise`: Levenberg-Marquardt on the residuals by
default, or any optax transformation) over unconstrained coordinates:
ln theta for positive parameters, a logistic map onto the valid interval
for Poisson's ratio and a restitution coefficient. The derivatives are
taken in forward mode (one pass carrying a tangent per fitted parameter),
cheaper than reverse mode for the one or two parameters an inversion fits.
Conditions on one column
and of one kind run as one ``vmap``-batched program over their amplitudes,
sharded over the local devices like :func:`jaxwave.sweep`.

The uncertainty comes from the curvature: with the residual Jacobian J in
the unconstrained coordinates (forward mode through the simulator, or
central differences of forward runs with ``slopes=h``), the
covariance is s^2 (J^T J)^-1, where s is the given relative ``noise`` of the
targets, or else estimated from the residuals when there are more residuals
than parameters. ``std_per_percent`` reports the 1-sigma relative error of
each parameter per 1 % of target noise, which is meaningful even for
noiseless targets.

A standard error from a few packings is itself uncertain: with n packings
it rests on n - 1 degrees of freedom. Each parameter's ``dof`` combines
those of the targets' errors (``Target.wave_speed_n``) and of the simulated
ensemble's scatter by Welch-Satterthwaite, weighted by how much each residual
moves the parameter (the simulated parts of different targets on the same
packings are taken as independent, which overstates the dof a little), and
``InversionResult.interval`` gives the Student-t interval at that dof.
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxwave.column import Column
from jaxwave.differentiable import differentiable_pulse, fixed_bins_of
from jaxwave.slopes import check_method, forward_gradient, jacobian
from jaxwave.engine.runs import BATCH, STEPS_PER_COLLISION, check_timestep, shard_batch
from jaxwave.ensemble import satterthwaite_dof
from jaxwave.material import Material, effective_modulus
from jaxwave.pulse import drive_speed
from jaxwave.pulse_drive import KINDS
from jaxwave.sensitivity import OBSERVABLES, TOP, observables_of
from jaxwave.tables import read_table
from jaxwave.wavespeed import SPEED_BINS

from .coverage import t_interval
from .minimise import levenberg_marquardt, optax_steps

ALIASES = {"E": "youngs_modulus", "nu": "poisson_ratio", "rho": "density", "mu": "friction",
           "damping": "damping_coefficient", "e": "damping_coefficient", "gamma_t": "tangential_damping"}
PARAMETERS = ("youngs_modulus", "poisson_ratio", "density", "friction", "damping_coefficient",
              "tangential_damping")
# Each observable's physical range (jaxwave.sensitivity.observables_of): a measured value outside it is refused.
OBSERVABLE_RANGES = {
    "speed_bed": ("> 0 m/s", lambda v: v > 0),
    "speed_top": ("> 0 m/s", lambda v: v > 0),
    "rotational_share": ("in [0, 1] (rotational KE over the total)", lambda v: 0 <= v <= 1),
    "energy_decay": ("a finite number of 1/m", lambda v: True),
    "vy_over_vx": (">= 0 (a ratio of peak speeds)", lambda v: v >= 0),
    "induced_pressure": (">= 0 Pa (a peak rise of the stress)", lambda v: v >= 0),
}


def parameter_name(name: str) -> str:
    """The Material field of ``name`` (a field or an alias such as "E")."""
    full = ALIASES.get(name, name)
    if full not in PARAMETERS:
        raise ValueError(f"unknown material parameter {name!r}: use one of {PARAMETERS} "
                         f"or the aliases {tuple(ALIASES)}")
    return full


def _interval(name: str, material: Material):
    """(lo, hi) of a bounded parameter, or None for a positive one."""
    if name == "poisson_ratio":
        return (-1.0, 0.5)
    if name == "damping_coefficient" and material.damping in ("tsuji", "coeff_restitution"):
        return (0.0, 1.0)
    return None


def _to_free(name, value, material):
    bounds = _interval(name, material)
    if bounds is None:
        return jnp.log(value)
    lo, hi = bounds
    x = (value - lo) / (hi - lo)
    return jnp.log(x / (1 - x))


def _from_free(name, z, material):
    bounds = _interval(name, material)
    if bounds is None:
        return jnp.exp(z)
    lo, hi = bounds
    return lo + (hi - lo) * jax.nn.sigmoid(z)


@dataclasses.dataclass(frozen=True)
class Observed:
    """One measured observable of :data:`jaxwave.sensitivity.OBSERVABLES`:
    its ``value`` (the observable's units), ``error`` its standard error
    (same units; None: not given) and ``n`` the packings behind that error
    (n - 1 degrees of freedom; None: known exactly)."""

    value: float
    error: float | None = None
    n: int | None = None

    def check(self, name: str):
        """Raise a ValueError naming the observable ``name`` where a field is out of range."""
        if name not in OBSERVABLES:
            raise ValueError(f"target observable must be one of {OBSERVABLES}, got {name!r}")
        if not np.isfinite(self.value):
            raise ValueError(f"target observable {name} must be a finite number, got {self.value}")
        valid, inside = OBSERVABLE_RANGES[name]
        if not inside(self.value):
            raise ValueError(f"target observable {name} must be {valid}, got {self.value:g}")
        if self.value == 0 and self.error is None:
            raise ValueError(f"target observable {name} is 0: give its error (its residual is relative without one)")
        if self.error is not None and not (np.isfinite(self.error) and self.error > 0):
            raise ValueError(f"target observable {name}'s error must be a positive number, got {self.error}")
        if self.n is not None and not (self.error is not None and float(self.n).is_integer() and self.n >= 2):
            raise ValueError(f"target observable {name}'s n must be an integer >= 2 (the packings behind its "
                             f"error) and needs an error, got {self.n}")


def _observed(value) -> Observed:
    """An :class:`Observed` from itself, a number, or a (value, error[, n]) sequence."""
    if isinstance(value, Observed):
        return value
    if isinstance(value, (tuple, list)):
        return Observed(*value)
    return Observed(float(value))


@dataclasses.dataclass(frozen=True)
class Target:
    """One measured condition: ``column`` (a shipped name, file or Column),
    ``kind``, ``amplitude`` (m; m/s for a compression), and the measured
    ``wave_speed`` (m/s) and/or ``arrival_times`` ((n_bins,) s, NaN: not
    measured). ``column`` may be an ensemble (a list of columns): the
    simulated speed is then the members' mean. ``wave_speed_error``: the
    standard error of the measured speed, m/s (e.g. over the packings it was
    measured on), and ``wave_speed_n`` the number of packings behind it (its
    n - 1 degrees of freedom; None: an error known exactly).
    ``observables``: {name: measured} for any of
    :data:`jaxwave.sensitivity.OBSERVABLES` (the rotational share of the KE,
    the energy decay with depth, ...), each an :class:`Observed`, a number or
    a (value, error[, n]) tuple, stored as :class:`Observed`; see
    :func:`invert_material`."""

    column: object
    kind: str
    amplitude: float
    wave_speed: float | None = None
    arrival_times: np.ndarray | None = None
    wave_speed_error: float | None = None
    wave_speed_n: int | None = None
    observables: dict | None = None

    def __post_init__(self):
        if self.column is None or (isinstance(self.column, str) and not self.column.strip()):
            raise ValueError(f"a target needs a column (a shipped name, a file or a Column, or a list of them), "
                             f"got {self.column!r}")
        if self.kind not in KINDS:
            raise ValueError(f"target kind must be one of {KINDS}, got {self.kind!r}")
        if not (np.isfinite(self.amplitude) and self.amplitude > 0):
            raise ValueError(f"target amplitude must be > 0, got {self.amplitude}")
        if self.wave_speed is None and self.arrival_times is None and not self.observables:
            raise ValueError("a target needs a wave_speed, arrival_times or observables")
        if self.observables is not None:
            if not isinstance(self.observables, dict):
                raise ValueError(f"target observables must be a dict {{name: value}}, got {self.observables!r}")
            object.__setattr__(self, "observables", {k: _observed(v) for k, v in self.observables.items()})
            for name, observed in self.observables.items():
                observed.check(name)
        if self.wave_speed is not None and not (np.isfinite(self.wave_speed) and self.wave_speed > 0):
            raise ValueError(f"target wave_speed must be a positive number of m/s, got {self.wave_speed}")
        if self.arrival_times is not None and not np.isfinite(self.arrival_times).sum() >= 2:
            raise ValueError("target arrival_times need at least two measured (finite) bins")
        if self.arrival_times is not None and np.nanmin(self.arrival_times) < 0:
            raise ValueError(f"target arrival_times must be >= 0 s (after the pulse starts), got "
                             f"{np.nanmin(self.arrival_times):g} s")
        if self.wave_speed_error is not None and not (np.isfinite(self.wave_speed_error)
                                                      and self.wave_speed_error > 0):
            raise ValueError(f"target wave_speed_error must be a positive number of m/s, got {self.wave_speed_error}")
        if self.wave_speed_error is not None and self.wave_speed is None:
            raise ValueError("a target's wave_speed_error needs its wave_speed")
        if self.wave_speed_n is not None and not (self.wave_speed_error is not None
                                                  and float(self.wave_speed_n).is_integer() and self.wave_speed_n >= 2):
            raise ValueError(f"target wave_speed_n must be an integer >= 2 (the packings behind wave_speed_error) "
                             f"and needs a wave_speed_error, got {self.wave_speed_n}")


def read_targets(path, column=None) -> list[Target]:
    """Targets from a CSV with columns ``kind``, ``amplitude`` and
    ``wave_speed`` and/or ``arrival_times`` (space-separated s), optionally
    ``wave_speed_error`` and ``wave_speed_n``, and ``column`` (or the ``column`` argument). A
    sweep table, or its ensemble table, is a valid file (read by
    :func:`jaxwave.tables.read_table`; a blank cell is no value)."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"target file {path} does not exist")
    rows = read_table(path)
    if not rows:
        raise ValueError(f"target file {path} has no rows (expected a header and one row per condition)")
    header = set(rows[0])
    missing = {"kind", "amplitude"} - header
    if missing or not header & {"wave_speed", "arrival_times"}:
        raise ValueError(f"target file {path} needs columns kind, amplitude and wave_speed or arrival_times; "
                         f"it has {sorted(header)}")
    if "column" not in header and column is None:
        raise ValueError(f"target file {path} has no 'column' column: pass the column")
    targets = []
    for line, row in enumerate(rows, start=2):
        try:
            speed, times, error, count = (_given(row.get(key)) for key in
                                          ("wave_speed", "arrival_times", "wave_speed_error", "wave_speed_n"))
            if not (row.get("column") or column):
                raise ValueError("the column cell is blank: name the column there, or pass it (read_targets(path, "
                                 "column), jaxwave invert --column)")
            targets.append(Target(row.get("column") or column, row["kind"], float(row["amplitude"]),
                                  None if speed is None else float(speed), times,
                                  None if error is None else float(error),
                                  None if error is None or count is None else int(float(count))))
        except (TypeError, ValueError) as error:
            raise ValueError(f"target file {path}, line {line}: {error}") from None
    return targets


def _given(cell):
    """A table cell as read by :func:`jaxwave.tables.read_table`, or None where it is blank
    (missing, "", NaN or an empty list of arrival times)."""
    if cell is None or (isinstance(cell, str) and not cell) or (isinstance(cell, float) and math.isnan(cell)):
        return None
    return None if isinstance(cell, np.ndarray) and cell.size == 0 else cell


@dataclasses.dataclass(frozen=True, eq=False)
class InversionResult:
    """The recovered ``material``; ``values`` {parameter: value}; ``std``
    {parameter: 1-sigma} (NaN without a noise level or spare residuals);
    ``std_per_percent`` {parameter: relative 1-sigma per 1 % target noise};
    ``dof`` {parameter: degrees of freedom of its std} (inf: a given noise
    level or exact target errors; see :meth:`interval`); ``free_std``
    {parameter: 1-sigma in the unconstrained coordinate of the fit};
    ``history``: one dict per step (loss, parameter values, gradient norm);
    ``loss_history``; ``residuals`` at the end; ``evaluations`` of the loss
    and gradient; ``converged``; ``seconds``."""

    material: Material
    values: dict
    std: dict
    std_per_percent: dict
    dof: dict
    free_std: dict
    history: list
    loss_history: list
    residuals: np.ndarray
    evaluations: int
    converged: bool
    seconds: float

    def interval(self, level: float = 0.95) -> dict:
        """{parameter: (low, high)}: the two-sided Student-t interval of
        ``level`` at the parameter's ``dof`` (the normal law when it is inf),
        +- t sigma in the unconstrained coordinate of the fit (ln theta, or
        the logistic coordinate of a bounded parameter) mapped back, so it
        stays inside the parameter's range. With a few packings behind the
        targets' and the simulated standard errors, these intervals, not
        +- 2 sigma, hold the truth at the stated rate (``inverse.coverage``)."""
        out = {}
        for n, v in self.values.items():
            z, half = _to_free(n, v, self.material), t_interval(level, self.dof[n]) * self.free_std[n]
            out[n] = (float(_from_free(n, z - half, self.material)), float(_from_free(n, z + half, self.material)))
        return out

    def to_dict(self) -> dict:
        def number(x):
            return None if not np.isfinite(x) else float(x)
        return {"values": {k: float(v) for k, v in self.values.items()},
                "std": {k: number(v) for k, v in self.std.items()},
                "std_per_percent": {k: number(v) for k, v in self.std_per_percent.items()},
                "dof": {k: number(v) for k, v in self.dof.items()},
                "free_std": {k: number(v) for k, v in self.free_std.items()},
                "interval_95": {k: [number(x) for x in v] for k, v in self.interval(0.95).items()},
                "history": self.history, "residuals": [float(r) for r in self.residuals],
                "evaluations": self.evaluations, "converged": self.converged, "seconds": self.seconds}


def _key(column):
    """A hashable identity of a target's column (an ensemble: of its members)."""
    if isinstance(column, (list, tuple)):
        return tuple(_key(c) for c in column)
    return str(column) if isinstance(column, (str, Path)) else id(column)


def _conditions(targets, material, pulse_options, bins):
    """Group the targets by (column, kind): (programs: one per ensemble
    member, amplitudes, targets) each; "rise-fixed" programs time exactly
    the speed's ``bins``."""
    fixed = fixed_bins_of(bins, pulse_options.get("arrival", "soft"))
    groups = {}
    for t in targets:
        groups.setdefault((_key(t.column), t.kind), []).append(t)
    out = []
    for members in groups.values():
        first = members[0]
        columns = list(first.column) if isinstance(first.column, (list, tuple)) else [first.column]
        programs = [differentiable_pulse(c, first.kind, first.amplitude, material=material, fixed_bins=fixed,
                                         **pulse_options) for c in columns]
        out.append((programs, np.array([t.amplitude for t in members]), members))
    return out


def _material_at(z, names, initial: Material) -> Material:
    """``initial`` with ``names`` set from the unconstrained coordinates ``z``."""
    return dataclasses.replace(initial.astype(jnp.float64),
                               **{n: _from_free(n, z[i], initial) for i, n in enumerate(names)})


# A residual's variance parts: (the target's share, its degrees of freedom,
# the simulated ensemble mean's share, its degrees of freedom); inf: known.
KNOWN = (1.0, math.inf, 0.0, math.inf)


def _over_error(difference, measured, spread, n, members: int):
    """(``difference`` over the standard error of the difference, its
    variance parts (4,)): ``measured`` the target's variance (``n`` packings
    behind it, None: known), ``spread`` the simulated ensemble mean's
    (``members`` packings, M - 1 degrees of freedom)."""
    total = measured + spread
    target_dof = math.inf if n is None else n - 1
    parts = jnp.stack([measured / total, target_dof, spread / total, members - 1 if members > 1 else math.inf])
    return difference / jnp.sqrt(total), jax.lax.stop_gradient(parts)


def _speed_residual(speeds, target: Target):
    """(residual, its variance parts (4,)): ln(mean simulated speed /
    measured); with the target's standard error, over the relative standard
    error of the difference, the target's and the simulated ensemble mean's
    (members' scatter / sqrt(M), M - 1 degrees of freedom) in quadrature."""
    speeds = jnp.stack(speeds)
    mean = jnp.mean(speeds)
    r = jnp.log(mean) - math.log(target.wave_speed)
    if target.wave_speed_error is None:
        return r, jnp.asarray(KNOWN)
    measured = (target.wave_speed_error / target.wave_speed) ** 2
    spread = (jax.lax.stop_gradient(jnp.var(speeds, ddof=1) / len(speeds) / mean**2) if len(speeds) > 1
              else 0.0)
    return _over_error(r, measured, spread, target.wave_speed_n, len(speeds))


def _observable_residuals(values, target: Target):
    """(residuals (k,), their variance parts (k, 4)) of the target's k
    observables from the members' values, each (len(OBSERVABLES),): the
    members' mean less the measured value, over |measured| where no error is
    given, else over the standard error of the difference (the measured error
    and the members' scatter / sqrt(M) in quadrature, as a speed's)."""
    values = jnp.stack(values)
    residuals, parts = [], []
    for name, observed in target.observables.items():
        members = values[:, OBSERVABLES.index(name)]
        difference = jnp.mean(members) - observed.value
        if observed.error is None:
            r, p = difference / abs(observed.value), jnp.asarray(KNOWN)
        else:
            spread = jax.lax.stop_gradient(jnp.var(members, ddof=1) / len(members)) if len(members) > 1 else 0.0
            r, p = _over_error(difference, observed.error**2, spread, observed.n, len(members))
        residuals.append(r)
        parts.append(p)
    return jnp.stack(residuals), jnp.stack(parts)


def _times_residual(times, target: Target):
    """((t - t*) / mean(t*) per bin, 0 where either run did not reach it;
    their variance parts (n_bins, 4))."""
    measured = jnp.asarray(target.arrival_times)
    both = jnp.isfinite(measured) & jnp.isfinite(times)
    scale = float(np.nanmean(target.arrival_times))
    r = jnp.where(both, (times - jnp.where(both, measured, 0.0)) / scale, 0.0)
    return r, jnp.tile(jnp.asarray(KNOWN), (len(measured), 1))


def _measured(program, material, amplitudes, n_targets: int, observe: bool, top: float):
    """One program's (arrival times (n_targets, n_bins) s, observables
    (n_targets, len(OBSERVABLES)) or None unless ``observe``) over its
    ``amplitudes``, as one batched run; NaN where a run failed."""
    def one(amplitude):
        bins, failed = program.bins(material, amplitude=amplitude, axis_name=BATCH)
        times = jnp.where(failed, jnp.nan, program.arrivals_of(bins, material, amplitude))
        if not observe:
            return times, None
        values = observables_of(bins, times, program.reference.bed_height, top)
        return times, jnp.where(failed, jnp.nan, values)

    times, values = jax.vmap(one, axis_name=BATCH)(shard_batch(amplitudes))
    return times[:n_targets], None if values is None else values[:n_targets]


def _residual_fn(conditions, names, initial: Material, bins, top: float = TOP):
    """``residuals(z) -> (r, (r, parts))``: r holds one residual per speed
    target, n_bins per arrival-time target and one per target observable,
    from each condition's members (their mean speed, times, observables);
    parts (len(r), 4) their variance parts."""
    def residuals(z):
        material = _material_at(z, names, initial)
        out = []
        for programs, amplitudes, targets in conditions:
            observe = any(t.observables for t in targets)
            measured = [_measured(p, material, amplitudes, len(targets), observe, top) for p in programs]
            for k, t in enumerate(targets):
                if t.wave_speed is not None:
                    out.append(_speed_residual([p.speed_of(ts[k], bins) for p, (ts, _) in zip(programs, measured)],
                                               t))
                if t.arrival_times is not None:
                    out.append(_times_residual(sum(ts[k] for ts, _ in measured) / len(measured), t))
                if t.observables:
                    out.append(_observable_residuals([values[k] for _, values in measured], t))
        r = jnp.concatenate([jnp.atleast_1d(r) for r, _ in out])
        return r, (r, jnp.concatenate([jnp.reshape(parts, (-1, 4)) for _, parts in out]))

    return residuals


def _with_errors(targets) -> set:
    """{whether each measured speed and observable carries a standard error}."""
    speeds = {t.wave_speed_error is not None for t in targets if t.wave_speed is not None}
    return speeds | {o.error is not None for t in targets for o in (t.observables or {}).values()}


def _checked(column, targets, params, initial, noise):
    """(parameter names, targets, initial material), validated."""
    from jaxwave.io import load_column
    names = tuple(parameter_name(p) for p in params)
    if not names or len(set(names)) != len(names):
        raise ValueError(f"params must name distinct material parameters, got {params!r}")
    if isinstance(targets, (str, Path)):
        targets = read_targets(targets, column)
    targets = [t if isinstance(t, Target) else Target(**{"column": column, **t}) for t in targets]
    if not targets:
        raise ValueError("targets must hold at least one condition")
    with_error = _with_errors(targets)
    if len(with_error) > 1:
        raise ValueError("give every speed target a wave_speed_error and every target observable an error, "
                         "or none")
    if with_error == {True} and noise is not None:
        raise ValueError("noise and the targets' standard errors both set the uncertainty: give one")
    if initial is None:
        source = column if column is not None else targets[0].column
        source = source[0] if isinstance(source, (list, tuple)) else source
        initial = (source if isinstance(source, Column) else load_column(source)).material
    for name in names:
        if name == "friction" and not initial.frictional:
            raise ValueError("inverting friction needs a frictional initial material (friction > 0)")
        if name == "damping_coefficient" and initial.damping is None:
            raise ValueError("inverting the damping coefficient needs a damped initial material")
    return names, targets, initial


def _timestep_bounds(conditions, initial: Material) -> list:
    """(scene, dt s, impact speed m/s, the largest E_eff / rho that dt
    resolves, m^2/s^2) of each program: the timestep check
    :func:`jaxwave.pulse` makes of its run (:func:`check_timestep`, at the
    impact speed of the condition's largest amplitude), passed at
    ``initial``; t_c (eq. 1) goes as (rho / E_eff)^(2/5)."""
    out = []
    for programs, amplitudes, _ in conditions:
        for program in programs:
            spec, column = program.reference.spec, program.reference.column
            impact = max(1.0, 2 * drive_speed(spec.kind, float(max(amplitudes)), spec.period))
            scene = spec.scene(column)
            t_c = check_timestep(scene, initial, spec.dt, impact)
            stiffest = float(effective_modulus(initial) / initial.density) * (t_c / (STEPS_PER_COLLISION
                                                                                     * spec.dt)) ** 2.5
            out.append((scene, spec.dt, impact, stiffest))
    return out


def _check_timestep(bounds, material: Material, names, step: int):
    """Refuse ``material``, where the fit's ``step`` took it, if a pulse's dt
    no longer resolves its collisions there (:func:`check_timestep`, as
    :func:`jaxwave.pulse` refuses it), naming the bound on each fitted
    parameter (the others at their values there)."""
    for scene, dt, impact, stiffest in bounds:
        try:
            check_timestep(scene, material, dt, impact)
        except ValueError as error:
            e, nu, rho = (float(getattr(material, n)) for n in ("youngs_modulus", "poisson_ratio", "density"))
            limits = {"youngs_modulus": f"youngs_modulus <= {stiffest * 2 * (1 - nu**2) * rho:.4g} Pa",
                      "density": f"density >= {e / (2 * (1 - nu**2)) / stiffest:.4g} kg/m^3",
                      "poisson_ratio": f"poisson_ratio^2 <= {1 - e / (2 * stiffest * rho):.4g}"}
            units = {"youngs_modulus": " Pa", "density": " kg/m^3"}
            reached = ", ".join(f"{n} = {float(getattr(material, n)):.4g}{units.get(n, '')}" for n in names)
            bound = "; ".join(limits[n] for n in names if n in limits)
            raise ValueError(f"the fit's step {step} took {reached}, outside what dt = {dt:g} s resolves: "
                             f"E / (2 (1 - nu^2) rho) must stay <= {stiffest:.4g} m^2/s^2 ({bound}): {error}. "
                             "Reduce dt, or check the targets: they ask for a stiffer or lighter material") from None


def _parameter_dofs(jac, parts, precision) -> np.ndarray:
    """Each parameter's degrees of freedom (p,): Welch-Satterthwaite over the
    variance parts of the residuals its estimate is a weighted sum of."""
    weights = (precision @ jac.T) ** 2           # (p, n): each residual's share of the parameter's variance
    shares = np.concatenate([weights * parts[:, 0], weights * parts[:, 2]], axis=1)
    dofs = np.concatenate([parts[:, 1], parts[:, 3]])
    return np.array([satterthwaite_dof(row, dofs) for row in shares])


def _jacobian(residuals, z, slopes: str | float):
    """(J (n, p), residuals (n,), variance parts (n, 4)) at ``z``, by
    :func:`jaxwave.slopes.jacobian` (``slopes``: its method; the residuals
    compiled once for central differences)."""
    jac, (_, (r, parts)) = jacobian(jax.jit(residuals), z, slopes)
    return np.asarray(jac), np.asarray(r), np.asarray(parts)


def _uncertainty(residuals, z, names, initial, noise, weighted: bool, slopes: str | float = "forward"):
    """(values, std, std_per_percent, dof, free_std, residuals at z) from the curvature
    (module docstring), with the Jacobian of :func:`_jacobian`; ``weighted``:
    the residuals are over their standard errors, so s = sqrt(max(1, chi2 / dof))."""
    jac, r, parts = _jacobian(residuals, z, slopes)
    precision = np.linalg.pinv(jac.T @ jac)
    dof = len(r) - len(names)
    chi2 = float(np.sum(r**2)) / dof if dof > 0 else math.nan
    if weighted:
        s = math.sqrt(max(1.0, chi2)) if dof > 0 else 1.0
        dofs = _parameter_dofs(jac, parts, precision)
    else:
        s = noise if noise is not None else math.sqrt(chi2)
        dofs = np.full(len(names), math.inf if noise is not None else (dof if dof > 0 else math.nan))
    values = {n: float(_from_free(n, z[i], initial)) for i, n in enumerate(names)}
    # d value / d z: value for ln-parameters, the logistic slope for bounded ones
    slope = {n: float(jax.grad(lambda q, n=n: _from_free(n, q, initial))(z[i])) for i, n in enumerate(names)}
    free_std = {n: s * math.sqrt(precision[i, i]) for i, n in enumerate(names)}
    std = {n: abs(slope[n]) * free_std[n] for n in names}
    per_percent = {n: abs(slope[n]) * 0.01 * math.sqrt(precision[i, i]) / abs(values[n]) for i, n in
                   enumerate(names)}
    return values, std, per_percent, dict(zip(names, map(float, dofs))), free_std, r


def _fit(residuals, z, optimizer, fit_slopes, report, check, **options):
    """(z, history, converged, evaluations): Levenberg-Marquardt on the
    residuals, or ``optimizer`` (optax) on their mean square with a
    forward-mode gradient (:mod:`inverse.minimise`)."""
    if optimizer is None:
        return levenberg_marquardt(residuals, z, report=report, check=check, slopes=fit_slopes, **options)

    @forward_gradient    # one forward pass carrying a tangent per parameter, cheaper than the reverse sweep
    def loss(z):
        return jnp.mean(residuals(z)[0] ** 2)

    return optax_steps(loss, z, optimizer, report=report, check=check, **options)


def invert_material(column, targets, params=("youngs_modulus",), initial: Material | None = None, *,
                    steps: int = 30, optimizer=None, tolerance: float = 1e-12, gradient_tolerance: float = 1e-8,
                    noise: float | None = None, bins=SPEED_BINS, top: float = TOP, progress: bool = True,
                    slopes: str | float = "forward", fit_slopes: str | float = "forward",
                    **pulse_options) -> InversionResult:
    """Fit ``params`` of ``initial`` so the simulated pulses match ``targets``.

    Args:
      column: the column of targets that do not name one (or of a target
        file): a column, or an ensemble (a list of columns), whose mean speed
        is fitted.
      targets: :class:`Target` objects, dicts of their fields, or a CSV path
        (:func:`read_targets`).
      params: Material fields or aliases ("E", "nu", "rho", "mu", "e").
      initial: the starting material (default the column's); its model terms
        (friction, damping) are kept.
      steps: optimiser steps at most; optimizer: an optax
        GradientTransformation on the loss (default None: Levenberg-Marquardt
        on the residuals, each evaluation one forward-mode pass giving the
        residuals and their Jacobian, :mod:`inverse.minimise`).
      tolerance: stop when the loss is below this, or (converged to a
        stationary point) the gradient norm below ``gradient_tolerance``.
      noise: relative 1-sigma of the targets, for ``std``. Targets with a
        ``wave_speed_error`` (observables with an ``error``) set it
        themselves: each speed or observable residual is over
        the standard error of the difference (the target's and the simulated
        ensemble mean's), so ``std`` includes the packing-to-packing scatter
        on both sides, inflated by sqrt(chi2 / dof) when that exceeds 1.
      bins: the speed's bins, numbered from 1 (two: between them; more: a fit over them), or "fit".
      top: m, the top section of a ``speed_top`` observable
        (:func:`jaxwave.sensitivity.observables_of`); observables are timed
        by the programs' ``arrival`` as the speeds are.
      slopes: the residuals' Jacobian behind the uncertainty: "forward"
        (forward mode at the end point), or a step h > 0 in the unconstrained
        coordinates (ln theta) for central differences of forward runs at
        z +- h, the trend's slope where contacts that start or stop slipping
        put steps in an observable that a derivative at one point does not
        see (docs/validation.md, "Sensitivity to friction"). ``steps=0``
        gives the uncertainty at ``initial`` alone.
      fit_slopes: the Jacobian the default minimiser steps with, as
        ``slopes``: "forward", or a central-difference step h, for residuals
        that move in steps (each evaluation then 2p + 1 forward runs).
      pulse_options: as :func:`jaxwave.pulse` (duration, dt, n_bins, ...).

    Targets outside their physical range (a share outside [0, 1], a speed
    <= 0) are refused before any run; a step that takes the material where
    dt no longer resolves a collision (:func:`jaxwave.engine.runs.check_timestep`,
    as :func:`jaxwave.pulse` refuses it) stops the fit with a ``ValueError``
    naming the bound on each fitted parameter.
    """
    check_method(slopes)
    check_method(fit_slopes)
    if not (isinstance(steps, int) and steps >= 0):
        raise ValueError(f"steps must be an integer >= 0, got {steps!r}")
    names, targets, initial = _checked(column, targets, params, initial, noise)
    start = time.perf_counter()
    conditions = _conditions(targets, initial, pulse_options, bins)
    bounds = _timestep_bounds(conditions, initial)
    residuals = _residual_fn(conditions, names, initial, bins, top)

    z = jnp.asarray([_to_free(n, getattr(initial, n), initial) for n in names], jnp.float64)

    def report(at):
        return {n: float(_from_free(n, at[i], initial)) for i, n in enumerate(names)}

    def check(at, step):
        _check_timestep(bounds, _material_at(at, names, initial), names, step)

    z, history, converged, evaluations = _fit(residuals, z, optimizer, fit_slopes, report, check, steps=steps,
                                              tolerance=tolerance, gradient_tolerance=gradient_tolerance,
                                              progress=progress)
    weighted = True in _with_errors(targets)
    values, std, per_percent, dofs, free_std, r = _uncertainty(residuals, z, names, initial, noise, weighted,
                                                               slopes)
    return InversionResult(dataclasses.replace(initial, **values), values, std, per_percent, dofs, free_std, history,
                           [h["loss"] for h in history], r, evaluations, converged, time.perf_counter() - start)
