"""Bin observables (docs/design.md §5), computed on device at every record.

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

import jax
import jax.numpy as jnp


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Bins:
    """Per-bin observables of one record (stacked over time by the scan).

    tke, rke: translational and rotational kinetic energy (eqs. 9, 8), J;
    ippe: inter-particle potential energy, J; wppe: wall potential energy,
    J; stress: longitudinal contact stress sigma_yy (virial of the
    grain-grain and grain-piston contacts over the bin volume, compressive
    positive), Pa; all (n_bins,). vmax: (n_bins, 3) largest |v_x|, |v_y|,
    |v_z|, m/s.
    """

    tke: jax.Array
    rke: jax.Array
    ippe: jax.Array
    wppe: jax.Array
    stress: jax.Array
    vmax: jax.Array


def bin_index(y, binned, bin_width, n_bins: int):
    """(N,) int32 bin of each centre height ``y`` (m); ``n_bins`` where not binned."""
    b = jnp.clip(jnp.floor(y / bin_width), 0, n_bins - 1).astype(jnp.int32)
    return jnp.where(binned, b, n_bins)


def bin_observables(index, n_bins: int, mass, inertia, velocity, angular_velocity, pair_energy,
                    wall_energy, virial, bin_volume) -> Bins:
    """Sum (or max) per-particle quantities into bins; ``angular_velocity`` and
    ``wall_energy`` may be None (no rotation, no wall); ``bin_volume`` m^3."""
    def total(x):
        return jax.ops.segment_sum(x, index, num_segments=n_bins + 1)[:n_bins]

    zeros = jnp.zeros(n_bins, velocity.dtype)
    tke = total(0.5 * mass * jnp.sum(velocity**2, -1))
    rke = zeros if angular_velocity is None else total(0.5 * inertia * jnp.sum(angular_velocity**2, -1))
    wppe = zeros if wall_energy is None else total(jnp.pad(wall_energy, (0, len(mass) - len(wall_energy))))
    vmax = jax.ops.segment_max(jnp.abs(velocity), index, num_segments=n_bins + 1)[:n_bins]
    return Bins(tke, rke, total(pair_energy), wppe, total(virial) / bin_volume, jnp.maximum(vmax, 0.0))


BINNINGS = ("eulerian", "lagrangian")


@dataclasses.dataclass(frozen=True, eq=False)
class BinSpec:
    """Where the bins are: ``n_bins`` slices of [0, ``height``] m along y,
    counting the particles where ``members`` (N,) is True (the bed grains).

    ``binning``: "eulerian" or "lagrangian" (module docstring).
    ``subtract_control``: the bins of a batched run hold each particle's
    motion (velocities) and energies less those of the batch's member 0 (the
    control: the same column undriven); kinetic energies are those of the
    velocity differences."""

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
