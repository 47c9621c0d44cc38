"""Drives of a prepared column (paper §2.2, docs/design.md §4): the scene of a pulse.

* ``"P"``: the piston follows y(t) = y0 - A sin(2 pi f t) for ``n_periods``
  periods, then holds.
* ``"S"``: the grains within ``shear_depth`` (default 2 max diameters) under
  the piston follow x(t) = x0 + A sin(2 pi f t) for ``n_periods`` periods (x
  prescribed; y and z free), then are released at rest at x0: like the P
  piston, the drive stops (for one step) and lets go. The piston shears with
  them (same x(t), then holds at x0); docs/design.md §4 says why the layer
  is released at rest and the piston moves with it.
* ``"compression"``: the piston enters at constant speed u (m/s).

``n_periods`` > 1 gives a continuous sinusoidal input. Amplitude and
frequency are traced parameters of the drive (one compiled engine serves a
whole amplitude sweep; derivatives with respect to them exist).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from .column import Column
from .scene import Kinematic, Scene

KINDS = ("P", "S", "compression")
PERIOD = 42e-6            # s, the paper's pulse period
SHEAR_DEPTH = 2.0         # max grain diameters under the piston driven by an S pulse


def sine_pulse(t, params):
    """A sin(2 pi f t) for t < n / f, then 0; ``params`` = (A m, f Hz, n)."""
    amplitude, frequency, n_periods = params[0], params[1], params[2]
    return jnp.where(t * frequency < n_periods, amplitude * jnp.sin(2 * jnp.pi * frequency * t), 0.0)


def piston_pulse(t, params):
    """P drive: the piston's displacement (3,) m, into the bed."""
    zero = jnp.zeros_like(t)
    return jnp.stack([zero, -sine_pulse(t, params), zero])


def shear_pulse(t, params):
    """S drive: the displacement (3,) m of the driven layer, along x."""
    zero = jnp.zeros_like(t)
    return jnp.stack([sine_pulse(t, params), zero, zero])


def piston_entry(t, params):
    """Constant-velocity compression: the piston's displacement (3,) m; ``params`` = (u m/s,)."""
    zero = jnp.zeros_like(t)
    return jnp.stack([zero, -params[0] * t, zero])


def validate_drive(kind: str, amplitude: float, period: float, dt: float, n_periods: int = 1):
    """Raise a clear ValueError for a drive that cannot be run."""
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    what = "speed (m/s)" if kind == "compression" else "amplitude (m)"
    if not np.isfinite(amplitude) or not amplitude > 0:
        raise ValueError(f"{what} must be > 0, got {amplitude}")
    if kind != "compression":
        if not period >= 10 * dt:
            raise ValueError(f"period must be at least 10 dt ({10 * dt:.3g} s) to resolve the pulse, got {period}")
        if not isinstance(n_periods, (int, np.integer)) or n_periods < 1:
            raise ValueError(f"n_periods must be a positive integer, got {n_periods!r}")


def shear_layer(column: Column, depth: float | None = None) -> np.ndarray:
    """(N,) bool: the bed grains whose centres lie within ``depth`` (m;
    default ``SHEAR_DEPTH`` max diameters) below the piston's lowest point."""
    grains = column.group == 0
    depth = SHEAR_DEPTH * 2 * column.radius[grains].max() if depth is None else depth
    if not depth > 0:
        raise ValueError(f"shear_depth must be > 0 m, got {depth}")
    bottom = column.bed_height
    return grains & (column.position[:, 1] > bottom - depth)


def pulse_scene(column: Column, kind: str, amplitude: float, period: float = PERIOD, n_periods: int = 1,
                shear_depth: float | None = None, dt: float = 1e-6) -> Scene:
    """The scene of a pulse on ``column``: at rest, wall at y = 0, no gravity;
    ``amplitude`` is m (or the piston speed, m/s, for ``"compression"``);
    ``dt`` (s): the S layer is held at rest for one step before its release."""
    params = (float(amplitude), 1.0 / float(period), float(n_periods))
    group = column.group.copy()
    if kind == "P":
        groups = (Kinematic(piston_pulse, rigid=True, params=params),)
    elif kind == "S":
        group[shear_layer(column, shear_depth)] = 2
        groups = (Kinematic(shear_pulse, rigid=True, params=params),
                  Kinematic(shear_pulse, axes="x", params=params, release=n_periods * float(period) + dt))
    else:
        groups = (Kinematic(piston_entry, rigid=True, params=(float(amplitude),)),)
    top = float(column.position[:, 1].max())
    return Scene(column.position, column.radius, group=group, lateral_width=column.width, wall=True,
                 groups=groups, height=2.0 * top + 0.1)
