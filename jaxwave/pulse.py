"""``pulse``: one wave experiment on a prepared column (paper §2.2, §3).

The run records, every ``record_every`` steps, the whole-column energies
and the per-bin observables of :mod:`jaxwave.engine.observers`; the result measures
arrival times and wave speeds (:mod:`jaxwave.wavespeed`) and pressures:

* confining pressure P_c: the column's target pressure;
* induced pressure (the default estimate, from the contacts): in each bin
  of the measurement window (bins 7..16) that the pulse reached, the peak of
  the longitudinal contact stress sigma_yy over the run less its value at
  t = 0; their mean. Bins the pulse did not reach do not count; a pulse that
  reached none of the window uses the bins it reached below the top two
  (which hold the driven grains).
* induced pressure from the piston: the peak of the grains' force on the
  piston over L^2, less P_c (what a load cell on the piston would show);
* stable pressure: P_c + induced pressure (paper §4.2).

A constant-velocity compression's arrivals are where each bin's energy
crosses half its plateau (1/2) M_bin u^2 (M_bin: the bin's grain mass at
t = 0); see :mod:`jaxwave.wavespeed`.

Bins count grains by their current centres (``binning="eulerian"``, the
default: the paper assigns each grain of its dump files "a bin in which its
center lies", frame by frame) or by their centres at t = 0
(``"lagrangian"``, LAMMPS ``compute chunk/atom ... ids once``).

``subtract_control=True`` runs the same column undriven (the control) in the
same batched program, as its member 0, and measures the pulse's own motion:
every bin observable comes from each particle's velocities and energies less
the control's (:class:`jaxwave.engine.observers.BinSpec`), so a prepared column's
residual motion drops out of arrivals, speeds and pressures.
"""

from __future__ import annotations

import dataclasses
import functools
import warnings

import jax
import numpy as np

from . import checks
from .column import Column, _hertz_overlap
from .engine.observers import BinSpec, Bins, bin_index
from .engine.runs import RunResult, STEPS_PER_COLLISION, diagnose, run, run_batch
from .ensemble import EnsemblePulse
from .material import Material, effective_modulus, hertz_collision_time
from .pulse_drive import PERIOD, pulse_scene
from .pulse_spec import PulseSpec, pulse_spec
from .wavespeed import FRONT_LEVEL, THRESHOLD, arrival_times, speed_between, speed_fit

WINDOW = (7, 16)          # bins (from 1) of the measurement window
SPEED_BINS = (16, 7)      # bins (from 1) of the default wave speed
TOP_BINS = 6              # the top bins (20-25 of 25: the driven grains and the S drive's near field)
MIN_BINS = 3              # reached bins below the top bins that speed_below_top needs


@dataclasses.dataclass(frozen=True, eq=False)
class PulseResult:
    """Records of one pulse (SI units). ``time`` (T,) s; ``bins``: per-bin
    (T, n_bins) ``tke``, ``rke``, ``ippe``, ``wppe``, ``stress`` and
    ``vmax`` (T, n_bins, 3); ``piston_force`` and ``wall_force`` (T,) N;
    ``bed_height`` m (the binned height); ``material``: the grains';
    ``run``: the engine's RunResult; ``spec``: the pulse's settings (with
    ``spec.subtract_control`` the bins, piston and wall forces are the
    pulse's own, the forces plus their values at t = 0). Methods taking
    ``method`` default to "front" for a compression and "peak" for a pulse."""

    kind: str
    amplitude: float
    period: float
    n_periods: int
    column: Column
    time: np.ndarray
    bins: Bins
    piston_force: np.ndarray
    wall_force: np.ndarray
    bed_height: float
    material: Material
    run: RunResult
    spec: PulseSpec | None = None

    @property
    def n_bins(self) -> int:
        return self.bins.tke.shape[1]

    @property
    def bin_kinetic_energy(self) -> np.ndarray:
        """(T, n_bins) translational + rotational KE per bin, J."""
        return self.bins.tke + self.bins.rke

    @property
    def bin_mass(self) -> np.ndarray:
        """(n_bins,) kg of bed grains in each bin at t = 0."""
        grains = self.column.group == 0
        mass = self.material.density * 4.0 / 3.0 * np.pi * self.column.radius[grains] ** 3
        index = bin_index(self.column.position[grains, 1], True, self.bed_height / self.n_bins, self.n_bins)
        return np.bincount(np.asarray(index), mass, self.n_bins)

    def arrival_times(self, method: str | None = None, threshold: float = THRESHOLD) -> np.ndarray:
        """(n_bins,) s, bin 1 first; NaN where not reached."""
        method = method or ("front" if self.kind == "compression" else "peak")
        level = FRONT_LEVEL * 0.5 * self.bin_mass * self.amplitude**2 if method == "front" else None
        return np.asarray(arrival_times(self.time, self.bin_kinetic_energy, method, threshold, level=level))

    def wave_speed(self, bins=SPEED_BINS, method: str | None = None) -> float:
        """m/s between two bins (numbered from 1); NaN if either was not reached."""
        if bins == SPEED_BINS and self.n_bins < max(SPEED_BINS):
            raise ValueError(f"the default bins {SPEED_BINS} need n_bins >= {max(SPEED_BINS)}; this pulse has "
                             f"n_bins={self.n_bins}: pass bins=(a, b) with a, b in 1..{self.n_bins}")
        return float(speed_between(self.arrival_times(method), self.bed_height, bins))

    def wave_speed_fit(self, method: str | None = None) -> float:
        """m/s from a least-squares fit over every reached bin."""
        return float(speed_fit(self.arrival_times(method), self.bed_height))

    @functools.cached_property
    def _below_top(self):
        """(arrival times (n_bins - TOP_BINS,) s, reached mask) of the bins below the top bins
        (computed once: the result is immutable)."""
        below = self.n_bins - TOP_BINS
        arrivals = np.asarray(arrival_times(self.time, self.bin_kinetic_energy[:, :below]))
        return arrivals, np.isfinite(arrivals)

    @property
    def speed_below_top(self) -> float:
        """m/s fitted over the bins below the top bins that the pulse reached
        (NaN if fewer than ``MIN_BINS``): where a pulse arrives, not where it is driven."""
        arrivals, reached = self._below_top
        height = self.bed_height * (self.n_bins - TOP_BINS) / self.n_bins
        return float(speed_fit(arrivals, height)) if reached.sum() >= MIN_BINS else float("nan")

    @property
    def bins_below_top(self) -> int:
        """How many bins below the top bins the pulse reached."""
        return int(self._below_top[1].sum())

    @property
    def vy_over_vx(self) -> float:
        """The median over the reached bins below the top bins of peak |v_y| /
        peak |v_x| (Fig. 6's envelopes; > 1: the motion is longitudinal; inf
        where no grain moved sideways, as in an aligned chain)."""
        reached = self._below_top[1]
        envelope = self.bins.vmax[:, :self.n_bins - TOP_BINS].max(0)
        vy, vx = envelope[reached, 1], envelope[reached, 0]
        ratio = np.divide(vy, vx, out=np.full_like(vy, np.inf), where=vx > 0)
        return float(np.median(ratio)) if reached.any() else float("nan")

    @property
    def confining_pressure(self) -> float:
        return self.column.confining_pressure

    @property
    def induced_pressure(self) -> float:
        """Pa, from the contact stress in the measurement window (module docstring)."""
        lo, hi = WINDOW
        reached = ~np.isnan(self.arrival_times())
        window = np.zeros(self.n_bins, bool)
        window[lo - 1:hi] = True
        window &= reached
        if not window.any():                  # a weak pulse: the reached bins below the driven two
            window = reached.copy()
            window[-2:] = False
        if not window.any():
            return float("nan")
        stress = self.bins.stress[:, window]
        return float(np.mean(stress.max(0) - stress[0]))

    @property
    def induced_pressure_piston(self) -> float:
        """Pa: peak force on the piston over L^2, less P_c."""
        return float(self.piston_force.max() / self.column.width**2 - self.confining_pressure)

    @property
    def stable_pressure(self) -> float:
        return self.confining_pressure + self.induced_pressure

    @property
    def peak_speed(self) -> float:
        """m/s: the fastest grain velocity component at any record, or the drive's if faster."""
        return max(float(self.bins.vmax.max()), drive_speed(self.kind, self.amplitude, self.period))

    @property
    def max_strain(self) -> float:
        """The largest overlap / R_eff of any contact at any record."""
        return float(np.max(self.run.max_strain))

    @property
    def warnings(self) -> list[str]:
        """Where the run left the model's validity (:func:`jaxwave.engine.runs.diagnose`)."""
        grains = self.column.group == 0
        dt = float(self.time[-1]) / self.n_steps
        return diagnose(self.run, self.material, dt, 2 * float(self.column.radius[grains].min()), self.peak_speed)

    @property
    def wall_seconds(self) -> float:
        return self.run.wall_seconds

    @property
    def n_steps(self) -> int:
        return self.run.n_steps

    @property
    def particle_steps_per_second(self) -> float:
        return self.run.particle_steps_per_second

    def summary(self) -> dict:
        """The JSON record of the pulse (CLI ``--json``)."""
        def number(x):
            return None if not np.isfinite(x) else float(x)

        return {"kind": self.kind, "amplitude": self.amplitude, "period": self.period,
                "n_periods": self.n_periods, "binning": self.spec.binning if self.spec else None,
                "subtract_control": bool(self.spec and self.spec.subtract_control),
                "confining_pressure": self.confining_pressure,
                "induced_pressure": number(self.induced_pressure),
                "induced_pressure_piston": number(self.induced_pressure_piston),
                "stable_pressure": number(self.stable_pressure),
                "wave_speed": number(self.wave_speed()) if self.n_bins >= max(SPEED_BINS) else None,
                "wave_speed_fit": number(self.wave_speed_fit()),
                **({"speed_below_top": number(self.speed_below_top), "bins_below_top": self.bins_below_top,
                    "vy_over_vx": number(self.vy_over_vx)} if self.n_bins > TOP_BINS else {}),
                "arrival_times": [number(t) for t in self.arrival_times()],
                "max_strain": self.max_strain, "peak_speed": self.peak_speed, "warnings": self.warnings,
                "n_particles": self.column.n_particles, "n_steps": self.n_steps,
                "wall_seconds": self.wall_seconds, "particle_steps_per_second": self.particle_steps_per_second}


def check_pulse_on_column(column, spec, material, summarised: bool = False):
    """Check what a pulse ``spec`` needs of ``column`` and ``material``
    (``summarised``: its ``PulseResult.summary()`` is reported, so the
    default speed bins must exist); warn where bins are thinner than a grain."""
    checks.material_or_none(material)
    if summarised:
        (lo, hi), (a, b) = WINDOW, SPEED_BINS
        checks.n_bins_for_window(spec.n_bins, max(hi, a, b), f"the summary's wave speed is measured between bins {a} "
                          f"and {b} and its induced pressure over bins {lo}..{hi}")
    grains = column.group == 0
    checks.bin_resolution(spec.n_bins, column.bed_height, 2 * float(np.mean(column.radius[grains])))


def drive_speed(kind: str, amplitude: float, period: float = PERIOD) -> float:
    """m/s: the drive's top speed (the piston's, or the S layer's)."""
    return amplitude if kind == "compression" else 2 * np.pi * amplitude / period


F32_RESOLUTION = 10     # f32 is refused-with-a-warning when static overlaps are below this many f32 ulps of y


def check_precision(column: Column, precision: str, material: Material | None = None):
    """Warn when f32 cannot hold the column's static state: its contact
    overlaps at P_c (Hertz, for the mean grain under P_c d^2) are below
    ``F32_RESOLUTION`` units of f32 rounding at the bed's height."""
    if precision != "f32":
        return
    material = column.material if material is None else material
    r = float(np.mean(column.radius[column.group == 0]))
    overlap = _hertz_overlap(column.confining_pressure * (2 * r) ** 2, r / 2, float(effective_modulus(material)))
    ulp = float(np.spacing(np.float32(column.bed_height)))
    if overlap < F32_RESOLUTION * ulp:
        warnings.warn(f"precision='f32' cannot resolve this column's static state: contact overlaps at "
                      f"P_c = {column.confining_pressure:g} Pa are ~{overlap:.2g} m, below {F32_RESOLUTION} f32 "
                      f"units ({ulp:.2g} m) at y = {column.bed_height:.3g} m; the column will not stay at rest. "
                      "Use 'f64' (docs/design.md §3).", stacklevel=3)


def largest_timestep(column: Column, kind: str, amplitude: float, period: float = PERIOD,
                     material: Material | None = None) -> float:
    """The largest dt (s) a pulse accepts: t_c / STEPS_PER_COLLISION at twice
    the drive's top speed (eq. 1, smallest grain), a travel per step of at
    most ``checks.MAX_STEP_TRAVEL`` smallest radii at that speed, and
    period / 10."""
    material = column.material if material is None else material
    grains = column.group == 0
    r_min = float(column.radius[grains].min())
    speed = max(1.0, 2 * drive_speed(kind, amplitude, period))
    t_c = float(hertz_collision_time(material, 2 * r_min, speed))
    dt = min(t_c / STEPS_PER_COLLISION, checks.MAX_STEP_TRAVEL * r_min / speed)
    return dt if kind == "compression" else min(dt, period / 10)


def check_drive_timestep(column: Column, spec: PulseSpec, amplitude: float, material: Material | None = None):
    """Refuse a ``spec.dt`` too large for the grain speed that ``amplitude``
    drives (:func:`largest_timestep`), naming the amplitude and the largest
    amplitude that dt takes; where the drive is slower than 1 m/s the
    amplitude does not set the limit (the run's own check applies)."""
    closing = 2 * drive_speed(spec.kind, amplitude, spec.period)
    largest = largest_timestep(column, spec.kind, amplitude, spec.period, material)
    if closing <= 1.0 or spec.dt <= largest:
        return
    material = column.material if material is None else material
    r_min = float(column.radius[column.group == 0].min())
    t_c_at_1 = float(hertz_collision_time(material, 2 * r_min, 1.0))
    fastest = min((t_c_at_1 / (STEPS_PER_COLLISION * spec.dt)) ** 5, checks.MAX_STEP_TRAVEL * r_min / spec.dt)
    unit, drive = ("m/s", "the piston moves") if spec.kind == "compression" else ("m", "the drive moves grains")
    most = fastest / 2 if spec.kind == "compression" else fastest / 2 * spec.period / (2 * np.pi)
    raise ValueError(f"amplitude {amplitude:g} {unit} is too large for dt = {spec.dt:g} s: the amplitude sets the "
                     f"grain speed ({drive} at up to {closing / 2:.3g} m/s, so grains close at {closing:.3g} m/s), "
                     f"and dt must be <= {largest:.3g} s at that speed; use dt <= {largest:.3g} s, or an "
                     f"amplitude <= {most:.3g} {unit} at this dt")


def pulse(column, kind: str | None = None, amplitude: float | None = None, *, spec: PulseSpec | None = None,
          material: Material | None = None, progress: bool | None = None, batched: bool | None = None,
          **settings):
    """Send a pulse into ``column`` (a :class:`Column`, a shipped name such
    as ``"seed-1000Pa"`` or a file path) and record it: a :class:`PulseResult`.
    For an ensemble (a list of those, e.g. :func:`jaxwave.load_ensemble`),
    the same pulse on every member: an :class:`~jaxwave.ensemble.EnsemblePulse`
    with means and standard errors; its members run as one batched program
    when ``batched`` (default: on accelerators; on CPU one after another,
    which is faster there: ``examples/bench_sweep.py --ensemble``).

    The pulse is ``spec`` (default :class:`~jaxwave.pulse_spec.PulseSpec`:
    a 1 mm P pulse) with ``kind``, ``amplitude`` and ``settings`` (any
    PulseSpec field: period, duration, dt, record_every, n_bins, precision,
    n_periods, shear_depth, skin, ...) replaced, e.g.
    ``pulse(column, "P", 1e-3, duration=2e-3)``. ``material``: default the
    column's; ``progress``: a progress bar.
    """
    from .io import load_column
    spec = pulse_spec(spec, kind=kind, amplitude=amplitude, **settings)
    if isinstance(column, (list, tuple)):
        return ensemble_pulse(column, spec, material=material, progress=progress, batched=batched)
    column = column if isinstance(column, Column) else load_column(column)
    checks.run_cost(spec.n_steps, column.n_particles * spec.n_steps * _runs_per_pulse(spec), spec.precision)
    return pulses(column, spec.kind, [spec.amplitude], spec=spec, material=material, progress=progress,
                  batched=False)[0]


def ensemble_pulse(columns, spec: PulseSpec, *, material: Material | None = None, progress: bool | None = None,
                   batched: bool | None = None) -> EnsemblePulse:
    """The pulse ``spec`` on each column of ``columns`` (see :func:`pulse`)."""
    from .io import load_ensemble
    columns = load_ensemble(list(columns))
    if not columns:
        raise ValueError("an ensemble must hold at least one column")
    checks.run_cost(spec.n_steps, sum(c.n_particles for c in columns) * spec.n_steps * _runs_per_pulse(spec),
                    spec.precision, f"this pulse on {len(columns)} packings")
    for column in columns:
        check_pulse_on_column(column, spec, material)
        check_precision(column, spec.precision, material)
        check_drive_timestep(column, spec, spec.amplitude, material)
    if batched is None:
        batched = jax.default_backend() != "cpu"
    materials = {material_key(column.material if material is None else material) for column in columns}
    if spec.subtract_control or len(materials) > 1 or len(columns) == 1:
        return EnsemblePulse(tuple(pulses(column, spec=spec, amplitudes=[spec.amplitude], material=material,
                                          progress=progress, batched=False)[0] for column in columns))
    material = columns[0].material if material is None else material
    scenes = [spec.scene(column) for column in columns]
    top = max(float(scene.height) for scene in scenes)            # one domain: the members share an engine
    scenes = [dataclasses.replace(scene, height=top) for scene in scenes]
    bins = [_bin_spec(column, spec) for column in columns]
    if not batched:
        runs = [run(scene, material, spec.dt, spec.n_steps, spec.record_every, skin=spec.skin,
                    **_run_options(spec, spec.amplitude, b, progress)) for scene, b in zip(scenes, bins)]
    else:
        runs = run_batch(scenes, material, spec.dt, spec.n_steps, spec.record_every,
                         **_run_options(spec, spec.amplitude, bins, progress))
    _record_throughput(runs, spec.precision)
    return EnsemblePulse(tuple(_result(spec, column, material, res, (res.body_force[:, 0], res.wall_force))
                               for column, res in zip(columns, runs)))


def _runs_per_pulse(spec: PulseSpec) -> int:
    """Runs per pulse: 2 with ``subtract_control`` (the pulse and its control)."""
    return 2 if spec.subtract_control else 1


def _record_throughput(runs, precision: str):
    """Record the particle-steps/s of finished ``runs`` for the next cost estimates (:func:`checks.run_cost`)."""
    checks.record_throughput(sum(r.scene.n_particles * r.n_steps for r in runs), sum(r.wall_seconds for r in runs),
                             precision)


def material_key(material: Material) -> tuple:
    """A material's fields as a hashable tuple (equal materials, equal keys)."""
    return tuple(str(getattr(material, f.name)) for f in dataclasses.fields(material))


def _bin_spec(column: Column, spec: PulseSpec) -> BinSpec:
    return BinSpec(spec.n_bins, column.bed_height, column.group == 0, spec.binning, spec.subtract_control)


def _run_options(spec: PulseSpec, largest_amplitude: float, bins, progress) -> dict:
    fastest = drive_speed(spec.kind, largest_amplitude, spec.period)
    return dict(precision=spec.precision, bins=bins, impact_speed=max(1.0, 2 * fastest), progress=progress)


def _result(spec: PulseSpec, column: Column, material: Material, res: RunResult, forces) -> PulseResult:
    piston, wall = forces
    return PulseResult(spec.kind, spec.amplitude, float(spec.period), int(spec.n_periods), column, res.time,
                       res.bins, piston, wall, column.bed_height, material, res, spec)


def pulses(column, kind: str | None = None, amplitudes=(1e-3,), *, spec: PulseSpec | None = None,
           material: Material | None = None, progress: bool | None = None, batched: bool = True,
           **settings) -> list[PulseResult]:
    """Pulses of one kind and several ``amplitudes`` on one column (the
    other arguments as :func:`pulse`), run as one ``vmap``-batched program
    (``batched``) or one after another."""
    from .io import load_column
    if not isinstance(column, Column):
        column = load_column(column)
    spec = pulse_spec(spec, kind=kind, **settings)
    specs = [spec.replace(amplitude=checks.number("amplitude", a, "m, or m/s for a compression"))
             for a in np.atleast_1d(amplitudes)]
    check_pulse_on_column(column, spec, material)
    check_precision(column, spec.precision, material)
    check_drive_timestep(column, spec, max(s.amplitude for s in specs), material)
    material = column.material if material is None else material
    options = _run_options(spec, max(s.amplitude for s in specs), _bin_spec(column, spec), progress)
    scenes = [s.scene(column) for s in specs]
    if (batched or spec.subtract_control) and spec.skin is not None:
        raise ValueError("skin is not an option of batched pulses or of subtract_control (they use the default)")
    if spec.subtract_control:
        control = [pulse_scene(column, spec.kind, 0.0, spec.period, spec.n_periods, spec.shear_depth, spec.dt)]
        runs, forces = [], []
        for batch in ([scenes] if batched else [[scene] for scene in scenes]):
            members = run_batch(control + batch, material, spec.dt, spec.n_steps, spec.record_every, **options)
            runs += members[1:]
            forces += [_force_differences(res, members[0]) for res in members[1:]]
    else:
        if batched:
            runs = run_batch(scenes, material, spec.dt, spec.n_steps, spec.record_every, **options)
        else:
            runs = [run(scene, material, spec.dt, spec.n_steps, spec.record_every, skin=spec.skin, **options)
                    for scene in scenes]
        forces = [(res.body_force[:, 0], res.wall_force) for res in runs]
    _record_throughput(runs, spec.precision)
    return [_result(s, column, material, res, f) for s, res, f in zip(specs, runs, forces)]


def _force_differences(res: RunResult, control: RunResult):
    """(piston, wall) forces (T,) N of ``res`` less the control's, plus the control's at t = 0
    (so that a force less its start value is the pulse's own)."""
    return tuple(x - x_c + x_c[0] for x, x_c in ((res.body_force[:, 0], control.body_force[:, 0]),
                                                  (res.wall_force, control.wall_force)))
