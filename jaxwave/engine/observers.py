"""What a record holds: observers of a state, composed into one ``Record``.

An observer is ``observe(state, contacts, p, m) -> dict`` of
:class:`Record` fields; :func:`observer` merges the ones a run asks for
(energies, contact loads and strain, bins, trajectory) and stamps the
time. The engine takes the composed observer, so what is measured is a
choice of the caller, not part of the step.

Bin observables (docs/design.md §5), computed on device at every record.

The bed between the wall (y = 0) and its top at the start of a run is cut
into ``n_bins`` equal slices along y; bin 0 here (bin 1 in the paper, the API
and the CLI) is at the wall, the last next to the piston. A particle counts
in the bin that holds its centre: by default its centre at the time of the
record ("eulerian": the paper's post-processing of dump files, and LAMMPS
``compute chunk/atom bin/1d`` with its default ``ids every``), or at the start
of the run ("lagrangian": each grain keeps its first bin, LAMMPS ``ids
once``). Centres above the top count in the last bin, below the wall in the
first.
Each contact's Hertz energy is split equally between its two particles, so a
bin's inter-particle energy holds half of each contact that crosses its edge.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from .layout import Layout

@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Bins:
    """Per-bin observables of one record (stacked over time by the scan).

    tke, rke: translational and rotational kinetic energy (eqs. 9, 8), J;
    ippe: inter-particle potential energy, J; wppe: wall potential energy,
    J; stress: longitudinal contact stress sigma_yy (virial of the
    grain-grain and grain-piston contacts over the bin volume, compressive
    positive), Pa; all (n_bins,). vmax: (n_bins, 3) largest |v_x|, |v_y|,
    |v_z|, m/s. momentum: (n_bins, 3) the bin's grain momentum sum m v along
    x, y, z, kg m/s (a bin's mean velocity is this over its mass).
    """

    tke: jax.Array
    rke: jax.Array
    ippe: jax.Array
    wppe: jax.Array
    stress: jax.Array
    vmax: jax.Array
    momentum: jax.Array


def bin_index(y, binned, bin_width, n_bins: int):
    """(N,) int32 bin of each centre height ``y`` (m); ``n_bins`` where not binned."""
    b = jnp.clip(jnp.floor(y / bin_width), 0, n_bins - 1).astype(jnp.int32)
    return jnp.where(binned, b, n_bins)


def bin_observables(index, n_bins: int, mass, inertia, velocity, angular_velocity, pair_energy,
                    wall_energy, virial, bin_volume) -> Bins:
    """Sum (or max) per-particle quantities into bins; ``angular_velocity`` and
    ``wall_energy`` may be None (no rotation, no wall); ``bin_volume`` m^3."""
    zeros = jnp.zeros_like(mass)
    columns = [0.5 * mass * jnp.sum(velocity**2, -1),
               zeros if angular_velocity is None else 0.5 * inertia * jnp.sum(angular_velocity**2, -1),
               pair_energy, zeros if wall_energy is None else jnp.pad(wall_energy, (0, len(mass) - len(wall_energy))),
               virial, *(mass * velocity[:, axis] for axis in range(3))]
    # One scatter of all eight columns: XLA's CPU scatter costs per index, not per column.
    sums = jax.ops.segment_sum(jnp.stack(columns, -1), index, num_segments=n_bins + 1)[:n_bins]
    tke, rke, ippe, wppe, virial_sum = (sums[:, k] for k in range(5))
    vmax = jax.ops.segment_max(jnp.abs(velocity), index, num_segments=n_bins + 1)[:n_bins]
    return Bins(tke, rke, ippe, wppe, virial_sum / bin_volume, jnp.maximum(vmax, 0.0), sums[:, 5:])


BINNINGS = ("eulerian", "lagrangian")


@dataclasses.dataclass(frozen=True, eq=False)
class BinSpec:
    """Where the bins are: ``n_bins`` slices of [0, ``height``] m along y,
    counting the particles where ``members`` (N,) is True (the bed grains).

    ``binning``: "eulerian" or "lagrangian" (module docstring).
    ``subtract_control``: the bins of a batched run hold each particle's
    motion (velocities) and energies less those of the batch's member 0 (the
    control: the same column undriven); kinetic energies are those of the
    velocity differences, momenta the mass times them (the pulse's own)."""

    n_bins: int
    height: float
    members: object
    binning: str = "eulerian"
    subtract_control: bool = False

    def __post_init__(self):
        if self.binning not in BINNINGS:
            raise ValueError(f"binning must be one of {BINNINGS}, got {self.binning!r}")
        if not isinstance(self.n_bins, int) or self.n_bins < 1:
            raise ValueError(f"n_bins must be a positive integer, got {self.n_bins!r}")
        if not self.height > 0:
            raise ValueError(f"bin height must be > 0 m, got {self.height}")


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Record:
    """One record (a time slice); stacked over time by ``lax.scan``. Fields
    an observer did not fill are None."""

    time: jax.Array
    kinetic_energy: jax.Array | None = None
    rotational_energy: jax.Array | None = None
    pair_energy: jax.Array | None = None
    wall_energy: jax.Array | None = None
    gravitational_energy: jax.Array | None = None
    wall_force: jax.Array | None = None      # () normal force of the grains on the wall, N
    body_force: jax.Array | None = None      # (B,) y force of the grains on each rigid body, N
    max_strain: jax.Array | None = None      # () largest overlap / R_eff of any contact
    bins: Bins | None = None
    position: jax.Array | None = None
    velocity: jax.Array | None = None
    angular_velocity: jax.Array | None = None


def energies(layout: Layout) -> Callable:
    """Kinetic, rotational, pair, wall and gravitational energy (J) of the scene."""
    dtype, terms, gravity = layout.dtype, layout.terms, layout.gravity

    def observe(state, c, p, m):
        rke = (0.5 * jnp.sum(0.4 * m * p.radius**2 * jnp.sum(state.angular_velocity**2, -1))
               if terms.frictional else jnp.zeros((), dtype))
        return dict(kinetic_energy=0.5 * jnp.sum(m * jnp.sum(state.velocity**2, -1)), rotational_energy=rke,
                    pair_energy=jnp.sum(c.pair_energy),
                    wall_energy=jnp.sum(c.wall_energy) if terms.wall else jnp.zeros((), dtype),
                    gravitational_energy=(gravity * jnp.sum(m * state.position[:, 1]) if gravity
                                          else jnp.zeros((), dtype)))

    return observe


def contact_loads(layout: Layout) -> Callable:
    """The grains' force on the wall and on each rigid body (N, along y), and
    the largest contact strain overlap / R_eff."""
    n_grains, n_bodies = layout.n_grains, layout.n_bodies
    member_body = jnp.asarray(layout.body_of_member)

    def observe(state, c, p, m):
        body = (jax.ops.segment_sum(c.force[n_grains:, 1], member_body, num_segments=n_bodies) if n_bodies
                else jnp.zeros((0,), layout.dtype))
        return dict(wall_force=c.wall_force, body_force=body, max_strain=c.max_strain)

    return observe


def bins(layout: Layout, n_bins: int, binning: str = "eulerian", control_axis: str | None = None) -> Callable:
    """The per-bin observables of :mod:`jaxwave.engine.observers` over ``n_bins`` bins:
    grains at their current centres ("eulerian") or their start ones
    ("lagrangian"); with ``control_axis`` (a batch's vmap axis), of each
    particle's velocities and energies less those of the batch's member 0."""
    terms, width = layout.terms, layout.lateral_width

    def observe(state, c, p, m):
        y = p.reference[:, 1] if binning == "lagrangian" else state.position[:, 1]
        per_particle = (state.velocity, state.angular_velocity, c.pair_energy, c.wall_energy if terms.wall else None,
                        c.virial)
        if control_axis is not None:
            per_particle = tuple(None if x is None else x - jax.lax.all_gather(x, control_axis)[0]
                                 for x in per_particle)
        velocity, omega, pair_energy, wall_energy, virial = per_particle
        return dict(bins=bin_observables(
            bin_index(y, p.binned, p.bin_width, n_bins), n_bins, m, 0.4 * m * p.radius**2, velocity, omega,
            pair_energy, wall_energy, virial, p.bin_width * (width**2 if width else np.nan)))

    return observe


def trajectory(layout: Layout) -> Callable:
    """Positions, velocities and angular velocities (N, 3) (zeros without friction)."""
    def observe(state, c, p, m):
        omega = state.angular_velocity if layout.terms.frictional else jnp.zeros_like(state.velocity)
        return dict(position=state.position, velocity=state.velocity, angular_velocity=omega)

    return observe


def observer(dt: float, *observers: Callable) -> Callable:
    """``observe(state, contacts, p, m) -> Record`` at ``state.step * dt`` s,
    filled by ``observers``."""
    def observe(state, c, p, m):
        fields = {}
        for one in observers:
            fields.update(one(state, c, p, m))
        return Record(state.step.astype(state.position.dtype) * dt, **fields)

    return observe
