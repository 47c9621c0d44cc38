"""One pulse's settings as one frozen object.

:class:`PulseSpec` carries everything that defines a pulse besides the
column and the material: the drive (kind, amplitude, period, number of
periods, the depth an S pulse shears), the time stepping and what is
recorded. :func:`jaxwave.pulse`, :func:`jaxwave.pulse.pulses` and
:func:`jaxwave.differentiable.differentiable_pulse` take its fields as
keyword arguments, or a whole ``spec=``. A field added here is an option of
all three.
"""

from __future__ import annotations

import dataclasses
import numbers

import numpy as np

from . import checks
from .engine.observers import BINNINGS
from .pulse_drive import KINDS, PERIOD, pulse_scene, validate_drive

DURATION, DT, RECORD_EVERY, N_BINS = 4e-3, 1e-6, 4, 25
BINNING = "eulerian"      # the paper's: see PulseSpec.binning
PULSE_METHODS = ("peak", "soft", "rise", "momentum")     # arrival methods of a P or S pulse


@dataclasses.dataclass(frozen=True)
class PulseSpec:
    """A pulse (SI units).

    Attributes:
      kind: "P", "S" or "compression" (see :mod:`jaxwave.pulse_drive`).
      amplitude: m (P, S); the piston speed in m/s for "compression".
      period: s (default 42 us); n_periods > 1: a continuous sine input.
      duration: s of simulated time; dt: s; record_every: steps per record.
      n_bins: bins along the bed; precision: "f64" or "f32".
      shear_depth: m of grains under the piston an S pulse drives (default
        2 max diameters).
      skin: neighbour skin, m (default 0.2 max radius; see :func:`jaxwave.run`).
      binning: "eulerian" (the default: a grain counts in the bin that holds
        its centre at each record, as the paper assigns the grains of its dump
        files) or "lagrangian" (the bin of its centre at t = 0).
      subtract_control: measure the pulse's own motion, v - v_control per
        grain, against the same column undriven, run in the same batched
        program (:func:`jaxwave.pulse.pulses`).
      method: how the result times arrivals (:mod:`jaxwave.wavespeed`):
        None (the kind's default: "front" for a compression, "peak" for a
        pulse), or "peak", "soft", "rise" or "momentum" for a P or S pulse
        (the run is the same whatever the method).
    """

    kind: str = "P"
    amplitude: float = 1e-3
    period: float = PERIOD
    duration: float = DURATION
    dt: float = DT
    record_every: int = RECORD_EVERY
    n_bins: int = N_BINS
    precision: str = "f64"
    n_periods: int = 1
    shear_depth: float | None = None
    skin: float | None = None
    binning: str = BINNING
    subtract_control: bool = False
    method: str | None = None

    def __post_init__(self):
        check_fields(self)
        checks.one_of("binning", self.binning, BINNINGS)

    @property
    def n_steps(self) -> int:
        """Steps of ``dt``: ``duration`` rounded to whole records."""
        return int(round(self.duration / self.dt / self.record_every)) * self.record_every

    def scene(self, column):
        """The :class:`~jaxwave.scene.Scene` of this pulse on ``column``."""
        return pulse_scene(column, self.kind, self.amplitude, self.period, self.n_periods, self.shear_depth,
                           self.dt)

    def replace(self, **changes) -> "PulseSpec":
        return dataclasses.replace(self, **changes)


def pulse_spec(spec: PulseSpec | None = None, **settings) -> PulseSpec:
    """``spec`` (default :class:`PulseSpec`) with ``settings`` (its field
    names) replaced; None values of ``kind`` and ``amplitude`` keep the spec's.
    The result is checked once, as it is made."""
    names = {f.name for f in dataclasses.fields(PulseSpec)}
    unknown = sorted(set(settings) - names)
    if unknown:
        raise TypeError(f"unknown pulse setting(s) {', '.join(unknown)}; the settings are {', '.join(sorted(names))}")
    for name in ("kind", "amplitude"):
        if settings.get(name, 0) is None:
            del settings[name]
    if spec is None:
        return PulseSpec(**settings)
    return dataclasses.replace(spec, **settings) if settings else spec


def check_fields(spec):
    """Check every field of a :class:`~jaxwave.pulse_spec.PulseSpec`
    (types, ranges, at least one record)."""
    checks.one_of("kind", spec.kind, KINDS)
    checks.number("amplitude", spec.amplitude, "m, or m/s for a compression")
    period, dt = checks.positive("period", spec.period, "s"), checks.positive("dt", spec.dt, "s")
    duration = checks.positive("duration", spec.duration, "s")
    record_every = checks.positive_int("record_every", spec.record_every)
    checks.positive_int("n_bins", spec.n_bins)
    checks.one_of("precision", spec.precision, checks.PRECISIONS)
    if not isinstance(spec.n_periods, (numbers.Integral, np.integer)) or isinstance(spec.n_periods, bool):
        raise ValueError(f"n_periods must be a positive integer, got {spec.n_periods!r}")
    for name in ("shear_depth", "skin"):
        if getattr(spec, name) is not None:
            checks.positive(name, getattr(spec, name), "m")
    if spec.method is not None:
        checks.one_of(f"method (of a {spec.kind} pulse)", spec.method, ("front",) if spec.kind == "compression" else PULSE_METHODS)
    validate_drive(spec.kind, float(spec.amplitude), period, dt, spec.n_periods)
    if spec.n_steps == 0:
        raise ValueError(f"duration must hold at least one record (record_every x dt = {record_every * dt:.3g} s), "
                         f"got {duration:.3g} s")
