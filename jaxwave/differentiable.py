"""Pulse runs as pure functions of the material and the drive, for ``jax.grad``.

:func:`wave_speed_fn` and :func:`arrival_times_fn` return ``f(material,
amplitude=None, frequency=None)``: the whole run (``lax.scan`` over chunks of
records) from the column at rest to the wave speed (m/s) or the per-bin
arrival times (s), traceable, so ``jax.grad(f)(material)`` is a
``Material`` of derivatives and ``jax.jvp`` works too. Arrivals are the soft
peaks of :mod:`jaxwave.wavespeed` (a compression's: its front crossings,
interpolated between records), their rises, or the leading lobes of the
bins' mean velocity along the drive (``arrival="momentum"``); which bins
count is decided without gradient, as in the forward measurement.

For a few parameters, forward mode is the cheaper derivative
(:mod:`jaxwave.slopes`: one pass carrying a tangent per parameter, with no
stored trajectory); :func:`inverse.invert_material` takes it.

Memory stays bounded in reverse mode: each chunk is a ``jax.checkpoint`` and
each record inside it another, so the backward pass keeps one state per
chunk, one per record of the chunk being replayed, and the residuals of one
record's steps (``record_every``).

The neighbour rows have the shapes the forward run at the construction
material ended with, and are fixed inside the traced program. If a run at another
material or drive overflows them, or loses a grain, ``f`` returns NaN
(never a number computed on a truncated list); build a new function there.
The model terms (friction and rotation, damping) are those of the
construction material: derivatives with respect to friction need a
frictional material, with respect to the damping coefficient a damped one.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from .engine.build import Engine, EngineSpec, make_engine
from .engine.layout import Particles
from .engine.loop import run_failed, scan_chunks
from .engine.neighbors import start_rows
from .engine.observers import BinSpec
from .engine.runs import _particles
from .material import Material
from .pulse import DRIVE_AXIS, PulseResult, pulse
from .pulse_spec import PulseSpec, pulse_spec
from .wavespeed import FRONT_LEVEL, SPEED_BINS, arrival_times, received, rise_times, speed_over

ARRIVALS = ("soft", "rise", "rise-fixed", "momentum")


def _records_per_chunk(n_records: int) -> int:
    """The divisor of ``n_records`` nearest its square root (the fewest stored states)."""
    divisors = [d for d in range(1, n_records + 1) if n_records % d == 0]
    return min(divisors, key=lambda d: abs(d - np.sqrt(n_records)))


@dataclasses.dataclass(frozen=True, eq=False)
class DifferentiablePulse:
    """One pulse as a traced program; build it with :func:`differentiable_pulse`.

    ``reference`` is the forward :class:`PulseResult` at the construction
    material (it sized the neighbour rows)."""

    kind: str
    reference: PulseResult
    engine: Engine
    particles: Particles
    rows: object
    body_rows: object
    n_chunks: int
    records_per_chunk: int
    arrival: str = "soft"
    reference_reached: np.ndarray | None = None   # (n_bins,) bool: the bins the reference reached (its rises)

    @property
    def time(self) -> np.ndarray:
        """(T,) s of the records."""
        n = 1 + self.n_chunks * self.records_per_chunk
        return np.arange(n) * self.engine.spec.record_every * self.engine.dt

    def _drives(self, amplitude, frequency):
        drives = []
        for params, release in self.particles.drives:
            if amplitude is not None:
                params = params.at[0].set(amplitude)
            if frequency is not None and params.shape[0] == 3:       # (A, f, n_periods) sine drives
                params = params.at[1].set(frequency)
                if np.isfinite(np.asarray(release)):              # the S layer: released after n periods
                    release = params[2] / frequency + self.engine.dt
            drives.append((params, release))
        return tuple(drives)

    def bins(self, material: Material, amplitude=None, frequency=None, axis_name=None):
        """The run's :class:`~jaxwave.engine.observers.Bins`, each (T, n_bins, ...),
        and a () bool: the run overflowed its rows or lost a grain (its numbers
        are not to be used). ``axis_name``: the ``vmap`` axis when batched (the
        members then rebuild their rows together, as in :func:`jaxwave.run_batch`)."""
        dtype = self.engine.dtype
        material = material.astype(dtype)
        cast = (lambda x: None if x is None else jnp.asarray(x, dtype))
        p = dataclasses.replace(self.particles, drives=self._drives(cast(amplitude), cast(frequency)))
        state, first = self.engine.init(material, p, self.rows, self.body_rows)
        chunk = functools.partial(self.engine.chunk, axis_name=axis_name, remat=True)
        state, recs = scan_chunks(chunk, state, (material, p), self.n_chunks, self.records_per_chunk)
        bins = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a[None], b]), first.bins, recs.bins)
        return bins, run_failed(state)

    def energies(self, material: Material, amplitude=None, frequency=None, axis_name=None):
        """(T, n_bins) kinetic energy per bin (J) and the failure flag of :meth:`bins`."""
        bins, failed = self.bins(material, amplitude, frequency, axis_name)
        return bins.tke + bins.rke, failed

    def velocity_of(self, bins, material: Material):
        """(T, n_bins) m/s of a run's ``bins``: each bin's mean velocity along
        the drive (:attr:`jaxwave.pulse.PulseResult.bin_velocity`; the bin
        masses scale with the density)."""
        with jax.ensure_compile_time_eval():          # the reference's numbers, not traced
            mass = self.reference.bin_mass / float(self.reference.material.density)
        mass = jnp.asarray(np.where(mass > 0, mass, np.inf), bins.momentum.dtype) * material.density
        return bins.momentum[..., DRIVE_AXIS[self.kind]] / mass

    def arrival_times(self, material: Material, amplitude=None, frequency=None, axis_name=None):
        """(n_bins,) s, bin 1 first; NaN where not reached or the run failed."""
        bins, failed = self.bins(material, amplitude, frequency, axis_name)
        return jnp.where(failed, jnp.nan, self.arrivals_of(bins, material, amplitude))

    def arrivals_of(self, bins, material: Material, amplitude=None):
        """(n_bins,) s: the arrivals in a run's ``bins`` (of :meth:`bins`, at
        ``material`` and ``amplitude``), timed by the program's ``arrival``."""
        time = jnp.asarray(self.time, self.engine.dtype)
        if self.arrival == "momentum":
            return arrival_times(time, None, "momentum", velocity=self.velocity_of(bins, material))
        ke = bins.tke + bins.rke
        if self.kind == "compression":
            u = self.reference.amplitude if amplitude is None else amplitude
            with jax.ensure_compile_time_eval():          # the reference's numbers, not traced
                mass = self.reference.bin_mass
            level = FRONT_LEVEL * 0.5 * jnp.asarray(mass, ke.dtype) * material.density \
                / self.reference.material.density * u**2
            return arrival_times(time, ke, "front", level=level)
        if self.arrival == "rise-fixed":
            return jnp.where(jnp.asarray(self.reference_reached), rise_times(time, ke), jnp.nan)
        return arrival_times(time, ke, self.arrival)

    def wave_speed(self, material: Material, amplitude=None, frequency=None, bins=SPEED_BINS, axis_name=None):
        """m/s over ``bins`` (:func:`jaxwave.wavespeed.speed_over`: two bin
        numbers, more, or "fit")."""
        return self.speed_of(self.arrival_times(material, amplitude, frequency, axis_name), bins)

    def speed_of(self, arrivals, bins=SPEED_BINS):
        """m/s of ``arrivals`` (n_bins,) over ``bins`` (as :meth:`wave_speed`)."""
        return speed_over(arrivals, self.reference.bed_height, bins)


def differentiable_pulse(column, kind: str | None = None, amplitude: float | None = None, *,
                         spec: PulseSpec | None = None, material: Material | None = None, arrival: str = "soft",
                         fixed_bins=None, **settings) -> DifferentiablePulse:
    """The pulse of :func:`jaxwave.pulse` (same arguments) as a traced
    program (``binning`` included; not ``subtract_control``); runs it forward
    once (validating the arguments) to size the rows. ``arrival``: how a
    pulse's bin arrival is timed, "soft" (the soft peak), "rise" (the
    crossing of half the bin's peak energy) or "momentum" (the leading lobe
    of the bin's mean velocity along the drive; :mod:`jaxwave.wavespeed`), the
    bins that count decided anew at each material as in a forward run; or
    "rise-fixed": rises, over the bins the forward run at the construction
    material reached, so that no bin enters or leaves the measurement as
    the material changes (the speed is then continuous in the material).
    ``fixed_bins`` (bin numbers from 1, "rise-fixed" only) names those bins
    instead, the same whatever the construction material; each needs a rise
    in the forward run."""
    if arrival not in ARRIVALS:
        raise ValueError(f"arrival must be one of {ARRIVALS}, got {arrival!r}")
    if fixed_bins is not None and arrival != "rise-fixed":
        raise ValueError(f'fixed_bins is an option of arrival="rise-fixed", not of {arrival!r}')
    from .io import load_column
    from .column import Column
    if not isinstance(column, Column):
        column = load_column(column)
    spec = pulse_spec(spec, kind=kind, amplitude=amplitude, **settings)
    if arrival == "momentum" and spec.kind == "compression":
        raise ValueError('arrival="momentum" times a P or S pulse; a compression is timed by its front')
    if fixed_bins is not None and not (len(fixed_bins) > 0 and all(1 <= int(k) <= spec.n_bins for k in fixed_bins)):
        raise ValueError(f"fixed_bins must be bin numbers in 1..{spec.n_bins} (n_bins), got {fixed_bins}")
    reference = pulse(column, spec=spec, material=material, progress=False)
    scene = spec.scene(column)
    if spec.subtract_control:
        raise ValueError("subtract_control is not an option of differentiable pulses")
    bins = BinSpec(spec.n_bins, column.bed_height, column.group == 0, spec.binning)
    options = EngineSpec(spec.dt, spec.record_every, precision=spec.precision, skin=spec.skin)
    engine = make_engine(scene, reference.material, options.with_bins(bins))
    particles = _particles(engine, scene, bins)
    rows, body_rows = start_rows(engine.rows, particles.reference, particles.radius, reference.run.rows)
    n_records = spec.n_steps // spec.record_every
    per_chunk = _records_per_chunk(n_records)
    reached = _fixed(reference, fixed_bins)   # here, outside any trace
    return DifferentiablePulse(spec.kind, reference, engine, particles, rows, body_rows, n_records // per_chunk,
                               per_chunk, arrival, reached)


def _fixed(reference: PulseResult, fixed_bins) -> np.ndarray:
    """(n_bins,) bool: the bins a "rise-fixed" pulse times, ``fixed_bins``
    (numbers from 1) or else those ``reference`` reached. A listed bin must
    have received the pulse (:func:`jaxwave.wavespeed.received`); its peak
    may come at the last record, as it does where the
    window ends on the rise, for its rise is continuous there."""
    if fixed_bins is None:
        return np.isfinite(reference.arrival_times("rise"))
    listed = np.zeros(reference.n_bins, bool)
    numbers = [int(k) for k in fixed_bins]
    listed[np.asarray(numbers) - 1] = True
    energy = reference.bin_kinetic_energy
    arrived = np.asarray(received(energy)) & np.isfinite(np.asarray(rise_times(reference.time, energy)))
    if not np.all(arrived[listed]):
        raise ValueError(f"fixed_bins {sorted(k for k in numbers if not arrived[k - 1])} have no rise in the forward "
                         "run (the pulse did not reach them): lengthen the duration or measure nearer the piston")
    return listed


def fixed_bins_of(bins, arrival: str):
    """The ``fixed_bins`` of a "rise-fixed" pulse whose speed is taken over
    ``bins``: the listed bins themselves (None for "fit" or another
    arrival), so the measurement is the same at every material and from
    every construction material."""
    return None if arrival != "rise-fixed" or isinstance(bins, str) else tuple(bins)


def wave_speed_fn(column, kind: str | None = None, amplitude: float | None = None, *, bins=SPEED_BINS,
                  **pulse_options):
    """``f(material, amplitude=None, frequency=None) -> wave speed`` (m/s) of
    the pulse ``jaxwave.pulse(column, kind, amplitude, **pulse_options)``,
    pure and traceable (see the module docstring); ``bins``: as
    :func:`jaxwave.wavespeed.speed_over` (two bin numbers, more, or "fit"). ``amplitude`` m (m/s for a compression) and
    ``frequency`` Hz override the drive's. ``f.program`` is the
    :class:`DifferentiablePulse`. With ``arrival="rise-fixed"`` and listed
    ``bins``, the rises are those of exactly the listed bins
    (:func:`fixed_bins_of`).

    For an ensemble (a list of columns, e.g. :func:`jaxwave.load_ensemble`),
    ``f`` is the mean of the members' speeds and ``f.programs`` their
    programs: its derivative is that of the ensemble mean, which follows the
    trend of the speed where one packing's follows that packing's wiggles
    (docs/design.md)."""
    pulse_options.setdefault("fixed_bins", fixed_bins_of(bins, pulse_options.get("arrival", "soft")))
    if isinstance(column, (list, tuple)):
        from .io import load_ensemble
        programs = [differentiable_pulse(c, kind, amplitude, **pulse_options) for c in load_ensemble(list(column))]

        def mean(material, amplitude=None, frequency=None):
            return sum(p.wave_speed(material, amplitude, frequency, bins) for p in programs) / len(programs)

        mean.programs, mean.program = programs, programs[0]
        return mean
    program = differentiable_pulse(column, kind, amplitude, **pulse_options)

    def f(material, amplitude=None, frequency=None):
        return program.wave_speed(material, amplitude, frequency, bins)

    f.program = program
    return f


def arrival_times_fn(column, kind: str | None = None, amplitude: float | None = None, **pulse_options):
    """``f(material, amplitude=None, frequency=None) -> (n_bins,)`` arrival
    times (s), as :func:`wave_speed_fn`."""
    program = differentiable_pulse(column, kind, amplitude, **pulse_options)

    def f(material, amplitude=None, frequency=None):
        return program.arrival_times(material, amplitude, frequency)

    f.program = program
    return f
