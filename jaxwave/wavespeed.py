"""Arrival times and wave speeds from per-bin kinetic energy (paper §3.2) or momentum.

A bin's arrival time is the time of its largest total kinetic energy
(``method="peak"``, the paper's), a differentiable soft peak: the mean
time weighted by exp(s (E / E_max - 1)) with sharpness s (``"soft"``), or
the pulse's rise: the first time the bin's energy crosses ``RISE_LEVEL`` of
its own peak, interpolated between records (``"rise"``; continuous in the
parameters where a soft peak jumps between two competing maxima). A bin
is *not reached* (NaN) when its largest energy is below ``threshold`` times
the largest of any bin but the one next to the piston (which holds the
driven grains), or falls on the last record (still rising); and the
incident front stops where the arrivals, walked down from the highest
reached bin, stop increasing steadily (a later peak in a lower bin is a
reflection from the wall, not the front): a bin whose delay after the bin above is not
positive or exceeds ``JUMP`` times the mean delay so far ends the front.
Bins are
numbered from 1 (at the wall) to n_bins (at the piston) in the arguments, as
in the paper. All functions take numpy or jax arrays.

A constant-velocity compression is a step, not a pulse: the grains behind
its front keep moving with the piston, so a bin's energy rises to a plateau
and never peaks. Its arrival (``method="front"``) is the first time the
bin's energy crosses ``level`` (J, per bin; :class:`jaxwave.pulse.PulseResult`
uses half the plateau, FRONT_LEVEL x (1/2) M_bin u^2), interpolated linearly
between records; a bin that never crosses it is not reached.

The coherent motion of a weak pulse (``method="momentum"``) is timed on the
bin-mean velocity along the pulse's axis, each bin's momentum over its mass
(what a geophone in the bin reads; :class:`jaxwave.pulse.PulseResult` passes
the control-subtracted one with ``subtract_control``): a bin's arrival is the
first local maximum of |v| that is at least ``LOBE_LEVEL`` of the bin's
largest |v| (its leading lobe), at the vertex of the parabola through that
record and its two neighbours (within half a record of it, and
differentiable). A bin is reached when the reached bins are contiguous from
the top bin down, each arrives later than the bin above, and its arrival
falls before the last ``TAIL`` of the record.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

METHODS = ("peak", "soft", "front", "rise", "momentum")
THRESHOLD = 1e-3        # a bin whose peak energy is below this x the largest bin's is not reached
SHARPNESS = 200.0       # of the soft peak
JUMP = 3.0              # a delay this many times the mean delay above it ends the incident front
FRONT_LEVEL = 0.5       # of a step front's kinetic-energy plateau
RISE_LEVEL = 0.5        # "rise": the first crossing of this fraction of the bin's own peak energy
LOBE_LEVEL = 0.5        # "momentum": the first local maximum of |v| at or above this fraction of the bin's largest
TAIL = 0.05             # "momentum": an arrival in this last fraction of the record is not one

SPEED_BINS = (16, 7)   # bins (from 1) of the default wave speed, nine bin widths apart


def received(energy, threshold: float = THRESHOLD):
    """(n_bins,) bool: bins whose largest energy is above ``threshold`` times
    the largest of any bin but the one next to the piston (the pulse got there)."""
    peak = jnp.max(jnp.asarray(energy), 0)
    return peak > threshold * jnp.max(peak[:-1])


def reached(energy, threshold: float = THRESHOLD):
    """(n_bins,) bool: bins the pulse reached (see module docstring): it got
    there, and the bin's largest energy is not on the last record."""
    energy = jnp.asarray(energy)
    last = jnp.argmax(energy, 0) == energy.shape[0] - 1
    return received(energy, threshold) & ~last


@functools.partial(jax.jit, static_argnames=("method",))
def arrival_times(time, energy, method: str = "peak", threshold: float = THRESHOLD, sharpness: float = SHARPNESS,
                  level=None, velocity=None):
    """(n_bins,) arrival time of each bin, s (NaN where not reached).

    ``time`` (T,) s; ``energy`` (T, n_bins) total kinetic energy per bin, J
    (unused, and may be None, for "momentum");
    ``level`` (n_bins,) J: the crossing level of ``method="front"``;
    ``velocity`` (T, n_bins) m/s: the bin-mean velocity that ``method="momentum"`` times.
    Jitted (one compiled program per shape and method, on the host as in a trace).
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    time = jnp.asarray(time)
    if method == "momentum":
        if velocity is None:
            raise ValueError('method="momentum" needs velocity: the bin-mean velocity (T, n_bins), m/s')
        t = lobe_times(time, jnp.asarray(velocity))
        return jnp.where(descending_from_top(t), t, jnp.nan)
    energy = jnp.asarray(energy)
    if method == "front":
        if level is None:
            raise ValueError('method="front" needs the crossing level (J per bin)')
        t = front_crossing(time, energy, level)
        return jnp.where(incident_front(t), t, jnp.nan)
    ok = reached(energy, threshold)
    if method == "rise":
        t = rise_times(time, energy)
        return jnp.where(ok & incident_front(jnp.where(ok, t, jnp.nan)), t, jnp.nan)
    if method == "peak":
        t = time[jnp.argmax(energy, 0)]
    else:
        energy = jnp.where(ok, energy, 1.0)        # no gradient through bins that were not reached
        weight = jnp.exp(sharpness * (energy / jnp.max(energy, 0) - 1.0))
        t = jnp.sum(time[:, None] * weight, 0) / jnp.sum(weight, 0)
    return jnp.where(ok & incident_front(jnp.where(ok, t, jnp.nan)), t, jnp.nan)


def lobe_times(time, velocity):
    """(n_bins,) s: each bin's leading lobe of ``velocity`` (T, n_bins) m/s,
    the first local maximum of |v| at or above ``LOBE_LEVEL`` of its largest,
    at the vertex of the parabola through it and its neighbouring records;
    NaN where there is none or it falls in the last ``TAIL`` of the record."""
    speed = jnp.abs(velocity)
    largest = jnp.max(speed, 0)
    middle = speed[1:-1]
    lobe = (middle > speed[:-2]) & (middle >= speed[2:]) & (middle >= LOBE_LEVEL * largest) & (largest > 0)
    i = jnp.argmax(lobe, 0) + 1
    columns = jnp.arange(speed.shape[1])
    before, at, after = speed[i - 1, columns], speed[i, columns], speed[i + 1, columns]
    curvature = before - 2 * at + after                      # < 0 at a local maximum with a lower neighbour
    shift = 0.5 * (before - after) / jnp.where(curvature < 0, curvature, -1.0)
    t = time[i] + shift * 0.5 * (time[i + 1] - time[i - 1])
    early = time[i] < time[0] + (1 - TAIL) * (time[-1] - time[0])
    return jnp.where(jnp.any(lobe, 0) & early, t, jnp.nan)


def descending_from_top(arrivals):
    """(n_bins,) bool: the bins reached by ``method="momentum"``: arrivals
    (n_bins,) s contiguous from the top bin down, each later than the one above."""
    def walk(carry, t):
        going, previous = carry
        keep = going & ~jnp.isnan(t) & (t > previous)
        return (keep, jnp.where(keep, t, previous)), keep

    arrivals = jax.lax.stop_gradient(jnp.asarray(arrivals))
    _, keep = jax.lax.scan(walk, (jnp.asarray(True), jnp.asarray(-jnp.inf, arrivals.dtype)), arrivals[::-1])
    return keep[::-1]


def rise_times(time, energy):
    """(n_bins,) s: each bin's first crossing of ``RISE_LEVEL`` of its own peak energy (see :func:`front_crossing`)."""
    return front_crossing(time, energy, RISE_LEVEL * jnp.max(energy, 0))


def front_crossing(time, energy, level):
    """(n_bins,) first time (s) each bin's ``energy`` (T, n_bins) J reaches
    ``level`` (n_bins,) J, interpolated between records; NaN if it never
    does or already had at the first record."""
    level = jnp.broadcast_to(jnp.asarray(level, energy.dtype), energy.shape[1:])
    above = energy >= level
    i = jnp.argmax(above, 0)                      # first record at or above the level
    ok = jnp.any(above, 0) & (i > 0)
    i = jnp.maximum(i, 1)
    columns = jnp.arange(energy.shape[1])
    e0, e1 = energy[i - 1, columns], energy[i, columns]
    fraction = (level - e0) / jnp.where(e1 > e0, e1 - e0, 1.0)
    return jnp.where(ok, time[i - 1] + fraction * (time[i] - time[i - 1]), jnp.nan)


def incident_front(arrivals):
    """(n_bins,) bool: the bins, contiguous from the highest reached bin
    downwards, whose arrivals increase steadily (see module docstring); bins
    next to the piston may be unreached (an S drive's released layer keeps
    moving, so its bins have no peak)."""
    def walk(carry, t):
        going, previous, total, count = carry
        delay = t - previous
        steady = (count < 2) | (delay <= JUMP * total / jnp.maximum(count, 1))
        keep = going & ~jnp.isnan(t) & ((count < 0) | ((delay > 0) & steady))
        total = total + jnp.where(keep & (count >= 0), delay, 0.0)
        going = keep | (count < 0)          # bins not reached next to the piston do not end the walk
        return (going, jnp.where(keep, t, previous), total, count + jnp.where(keep, 1, 0)), keep

    arrivals = jax.lax.stop_gradient(jnp.asarray(arrivals))
    start = (jnp.asarray(True), jnp.zeros((), arrivals.dtype), jnp.zeros((), arrivals.dtype), jnp.asarray(-1))
    _, keep = jax.lax.scan(walk, start, arrivals[::-1])
    return keep[::-1]


def bin_centres(n_bins: int, height: float):
    """(n_bins,) heights of the bin centres above the wall, m."""
    return (jnp.arange(n_bins) + 0.5) * (height / n_bins)


def speed_between(arrivals, height: float, bins=SPEED_BINS):
    """Wave speed (m/s) from the arrival times (n_bins,) of two bins
    (numbered from 1): their centre distance over the time between them."""
    n_bins = arrivals.shape[0]
    a, b = bins
    for k in bins:
        if not 1 <= k <= n_bins:
            raise ValueError(f"bins are numbered 1..{n_bins}, got {k}")
    if a == b:
        raise ValueError(f"bins must differ, got {bins}")
    return abs(a - b) * (height / n_bins) / jnp.abs(arrivals[b - 1] - arrivals[a - 1])


def speed_over(arrivals, height: float, bins="fit"):
    """Wave speed (m/s) of the arrival times (n_bins,): ``"fit"``, the fit
    over every reached bin; two bin numbers (from 1), the speed between
    them; three or more, the fit over exactly those bins (NaN if fewer
    than 3 of them were reached)."""
    if isinstance(bins, str):
        if bins != "fit":
            raise ValueError(f'bins must be bin numbers or "fit", got {bins!r}')
        return speed_fit(arrivals, height)
    bins = tuple(int(k) for k in bins)
    if len(bins) == 2:
        return speed_between(arrivals, height, bins)
    n_bins = arrivals.shape[0]
    if len(bins) < 2 or len(set(bins)) != len(bins) or not all(1 <= k <= n_bins for k in bins):
        raise ValueError(f"bins must be two or more different bin numbers in 1..{n_bins}, got {bins}")
    listed = np.zeros(n_bins, bool)
    listed[np.asarray(bins) - 1] = True
    return speed_fit(jnp.where(listed, arrivals, jnp.nan), height)


def speed_fit(arrivals, height: float):
    """Wave speed (m/s): least squares of bin-centre height on arrival time
    over the reached bins (NaN with fewer than 3)."""
    arrivals = jnp.asarray(arrivals)
    y = bin_centres(arrivals.shape[0], height)
    ok = ~jnp.isnan(arrivals)
    n = jnp.sum(ok)
    t = jnp.where(ok, arrivals, 0.0)
    t_mean, y_mean = jnp.sum(t) / n, jnp.sum(jnp.where(ok, y, 0.0)) / n
    cov = jnp.sum(jnp.where(ok, (t - t_mean) * (y - y_mean), 0.0))
    var = jnp.sum(jnp.where(ok, (t - t_mean) ** 2, 0.0))
    return jnp.where(n >= 3, jnp.abs(cov / jnp.where(var > 0, var, 1.0)), jnp.nan)
