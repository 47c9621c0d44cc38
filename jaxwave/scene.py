"""A scene: particle arrays plus the boundary and physics terms it declares.

A scene is data. Its groups say how particles move: group 0 is free; group
g >= 1 follows ``groups[g - 1]``, a :class:`Kinematic` drive or a force
controlled :class:`Slab`. Only the terms a scene declares (wall, gravity,
background damping, drives, bodies) are compiled into its step.
"""

from __future__ import annotations

import copy
import dataclasses
import numbers
from typing import Callable, Union

import numpy as np

from .checks import integer_ids, non_negative, number
from .material import effective_radius

# Beyond delta / R_eff = 0.1 the Hertz half-space assumptions no longer hold.
MAX_RELATIVE_OVERLAP = 0.1
DASHPOT_MASSES = ("member", "infinite")   # Kinematic.dashpot_mass


@dataclasses.dataclass(frozen=True)
class Kinematic:
    """Members follow ``initial position + displacement(t)`` on ``axes``.

    Args:
      displacement: traceable ``t (s) -> (3,)`` displacement (m), or
        ``(t, params) -> (3,)`` with ``params``; its time derivative (by
        ``jax.jvp``) is the members' prescribed velocity.
      axes: the prescribed axes, e.g. "x" for a shear drive (y and z stay
        free) or "xyz".
      rigid: the members are one rigid body (a piston of small spheres): they
        do not touch each other and are kept out of the neighbour rows (their
        contacts with other grains go through a short separate pair list).
        Requires ``axes="xyz"``.
      params: numbers passed to ``displacement`` (amplitude, frequency, ...):
        traced, so scenes that differ only in them share one compiled engine
        and derivatives with respect to them exist.
      release: s: after this time the axes are no longer prescribed (the
        members move freely); None: never. Traced like ``params``.
      dashpot_mass: what a rigid group's member brings to the m_eff of a
        damped contact (dashpot and Mindlin damping): "member", its own mass
        (LAMMPS's convention for atoms on ``fix move``; the default), or
        "infinite", m_eff = the grain's mass (LAMMPS ``fix freeze`` atoms: an
        immovable body). Only the dissipative terms depend on it.
    """

    displacement: Callable
    axes: str = "xyz"
    rigid: bool = False
    params: tuple = dataclasses.field(default=None, compare=False)
    release: float | None = dataclasses.field(default=None, compare=False)
    dashpot_mass: str = "member"

    def __post_init__(self):
        if not self.axes or set(self.axes) - set("xyz") or len(set(self.axes)) != len(self.axes):
            raise ValueError(f"axes must be a non-empty subset of 'xyz', got {self.axes!r}")
        if self.rigid and sorted(self.axes) != ["x", "y", "z"]:
            raise ValueError(f"a rigid Kinematic group must prescribe axes='xyz', got {self.axes!r}")
        if self.rigid and self.release is not None:
            raise ValueError("a rigid Kinematic group cannot be released (release must be None)")
        if self.dashpot_mass not in DASHPOT_MASSES:
            raise ValueError(f"dashpot_mass must be one of {DASHPOT_MASSES}, got {self.dashpot_mass!r}")
        if self.dashpot_mass != "member" and not self.rigid:
            raise ValueError('dashpot_mass="infinite" needs a rigid group (driven grains damp with their own mass)')

    @property
    def takes_params(self) -> bool:
        return self.params is not None


@dataclasses.dataclass(frozen=True)
class Slab:
    """A rigid body of spheres that moves along y only, under ``force`` plus
    the contact forces of the grains on it (and gravity, if the scene has it).

    Args:
      force: external force along +y, N: a number or a traceable ``t -> N``
        (a piston pressing down with pressure P on area L^2 is ``-P L^2``).
      mass: kg; None means the members' total mass.
    """

    force: Union[float, Callable] = 0.0
    mass: float | None = None

    def __post_init__(self):
        if self.mass is not None and not self.mass > 0:
            raise ValueError(f"Slab mass must be > 0 kg, got {self.mass}")

    rigid = True
    axes = "xyz"
    params = None
    release = None
    takes_params = False
    dashpot_mass = "body"        # contacts damp against the body's whole mass (LAMMPS fix rigid)


def _as_array(name, value, shape, dtype=np.float64):
    arr = np.asarray(value, dtype=dtype)
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    if dtype is np.float64 and not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite")
    return arr


@dataclasses.dataclass(frozen=True, eq=False)
class Scene:
    """Particles and boundaries (SI units).

    Args:
      position: (N, 3) sphere centres, m. The column axis is y.
      radius: (N,) radii, m (> 0).
      velocity: (N, 3) m/s; default zeros.
      group: (N,) int; 0 free, g >= 1 follows ``groups[g - 1]``.
      groups: the :class:`Kinematic` / :class:`Slab` specifications.
      lateral_width: L, m: x and z periodic in [0, L); None: free in x and z.
      wall: a flat wall at y = 0 (grains must start above it).
      gravity: g, m/s^2, along -y; 0 means no gravity term.
      background_damping: gamma, 1/s: a viscous force -gamma m v on free
        grains (bed settling only); 0 means no damping term.
      angular_velocity: (N, 3) rad/s; default zeros (used only with friction).
      height: upper bound of the domain in y, m; a grain above it (or below
        the wall, or NaN) stops the run with an error naming step and grain.
        Default: the top of the scene plus its extent (at least 10 diameters).
      lateral_bounds: ((x_lo, x_hi), (z_lo, z_hi)), m, of a free scene
        (``lateral_width=None``): a grain outside them stops the run with an
        error naming step and grain. Default: the initial x and z extent
        widened on each side by that extent (at least 10 diameters).
      minimize: FIRE energy minimisation in place of dynamics (free grains
        and slabs; Bitzek et al. 2006): the path is not physical, the end
        state is force balanced. For preparing packings.
    """

    position: np.ndarray
    radius: np.ndarray
    velocity: np.ndarray | None = None
    group: np.ndarray | None = None
    lateral_width: float | None = None
    wall: bool = False
    gravity: float = 0.0
    groups: tuple = ()
    background_damping: float = 0.0
    angular_velocity: np.ndarray | None = None
    height: float | None = None
    minimize: bool = False
    lateral_bounds: tuple | None = None

    def __post_init__(self):
        position = np.asarray(self.position, dtype=np.float64)
        if position.ndim != 2 or position.shape[1] != 3 or len(position) == 0:
            raise ValueError(f"position must have shape (N, 3) with N >= 1, got {position.shape}")
        n = len(position)
        position = _as_array("position", position, (n, 3))
        radius = _as_array("radius", self.radius, (n,))
        if np.any(radius <= 0):
            raise ValueError(f"radius must be > 0 m, got min {radius.min()}")
        velocity = _as_array("velocity", np.zeros((n, 3)) if self.velocity is None else self.velocity, (n, 3))
        omega = _as_array("angular_velocity",
                          np.zeros((n, 3)) if self.angular_velocity is None else self.angular_velocity, (n, 3))
        group = integer_ids("group", np.zeros(n, np.int64) if self.group is None else self.group, n)
        groups = tuple(self.groups)
        for spec in groups:
            if not isinstance(spec, (Kinematic, Slab)):
                raise ValueError(f"groups must hold Kinematic or Slab, got {type(spec).__name__}")
        if np.any(group < 0) or np.any(group > len(groups)):
            raise ValueError(f"group ids must be in [0, {len(groups)}] (0 free, g -> groups[g-1]), "
                             f"got range [{group.min()}, {group.max()}]")
        for g in range(1, len(groups) + 1):
            if not np.any(group == g):
                raise ValueError(f"group {g} ({type(groups[g - 1]).__name__}) has no members")
        if self.lateral_width is not None:
            if (not isinstance(self.lateral_width, numbers.Real) or isinstance(self.lateral_width, bool)
                    or not 0 < self.lateral_width < np.inf):
                raise ValueError(f"lateral_width must be a finite number > 0 m, or None, got {self.lateral_width!r}")
            if self.lateral_width < 3 * 2 * radius.max():
                raise ValueError(f"lateral_width must be at least 3 max diameters "
                                 f"({6 * radius.max():.4g} m), got {self.lateral_width}")
        gravity = non_negative("gravity", self.gravity, "m/s^2, along -y")
        background_damping = non_negative("background_damping", self.background_damping, "1/s")
        if self.wall and np.any(position[:, 1] <= 0):
            i = int(np.argmin(position[:, 1]))
            raise ValueError(f"with wall=True every grain must start above y = 0; grain {i} is at y = {position[i, 1]}")
        height = self.height
        if height is None:
            span = position[:, 1].max() - min(position[:, 1].min(), 0.0 if self.wall else np.inf)
            height = position[:, 1].max() + max(span, 20 * radius.max())
        elif not number("height", height, "m") > position[:, 1].max():
            raise ValueError(f"height must be above the highest grain ({position[:, 1].max()} m), got {height}")
        for name, value in [("position", position), ("radius", radius), ("velocity", velocity),
                            ("angular_velocity", omega), ("group", group), ("groups", groups),
                            ("height", float(height)), ("gravity", gravity),
                            ("background_damping", background_damping),
                            ("lateral_bounds", self._lateral_bounds(position, radius))]:
            object.__setattr__(self, name, value)
        worst = max_relative_overlap(self)
        if worst[0] > MAX_RELATIVE_OVERLAP:
            raise ValueError(
                f"initial overlap of grains {worst[1]} and {worst[2]} is {worst[0]:.3g} R_eff; "
                f"Hertz contact holds for overlap/R_eff <= {MAX_RELATIVE_OVERLAP}")

    def _lateral_bounds(self, position, radius):
        """((x_lo, x_hi), (z_lo, z_hi)) m of a free scene; None when periodic."""
        if self.lateral_width is not None:
            return None
        if self.lateral_bounds is not None:
            (x_lo, x_hi), (z_lo, z_hi) = self.lateral_bounds
            bounds = tuple((number("lateral_bounds", lo, "m"), number("lateral_bounds", hi, "m"))
                           for lo, hi in ((x_lo, x_hi), (z_lo, z_hi)))
            for axis, (lo, hi), k in zip("xz", bounds, (0, 2)):
                if not lo < position[:, k].min() <= position[:, k].max() < hi:
                    raise ValueError(f"lateral_bounds must hold every grain: {axis} spans "
                                     f"[{position[:, k].min()}, {position[:, k].max()}] m, got ({lo}, {hi})")
            return bounds
        span = np.ptp(position, axis=0)
        margin = np.maximum(span, 20 * radius.max())
        lo, hi = position.min(0) - margin, position.max(0) + margin
        return (float(lo[0]), float(hi[0])), (float(lo[2]), float(hi[2]))

    @property
    def n_particles(self) -> int:
        return len(self.radius)

    @property
    def rigid_member(self) -> np.ndarray:
        """(N,) bool: members of rigid bodies (kept out of the neighbour rows)."""
        rigid = np.array([False] + [spec.rigid for spec in self.groups])
        return rigid[self.group]

    def replace(self, **changes) -> "Scene":
        return dataclasses.replace(self, **changes)

    def with_height(self, height: float) -> "Scene":
        """This scene with its domain top at ``height`` (m), checked against the
        highest grain only: the rest of the scene was validated when it was made."""
        if not number("height", height, "m") > self.position[:, 1].max():
            raise ValueError(f"height must be above the highest grain ({self.position[:, 1].max()} m), got {height}")
        scene = copy.copy(self)
        object.__setattr__(scene, "height", float(height))
        return scene


def max_relative_overlap(scene: Scene):
    """Largest delta / R_eff over grain pairs and wall contacts (numpy, no
    compilation), with the indices involved: ``(value, i, j)``, j = -1 for the
    wall. Pairs inside one rigid body are ignored."""
    pos, rad = scene.position, scene.radius
    body = np.where(scene.rigid_member, scene.group, -1)
    best = (0.0, -1, -1)
    if scene.wall:
        rel = (rad - pos[:, 1]) / rad
        i = int(np.argmax(rel))
        best = (float(rel[i]), i, -1)
    for a, b, dist in near_pairs(pos, rad, scene.lateral_width):
        r_eff = effective_radius(rad[a], rad[b])
        rel = (rad[a] + rad[b] - dist) / r_eff
        rel[(body[a] >= 0) & (body[a] == body[b])] = 0.0
        m = int(np.argmax(rel))
        if rel[m] > best[0]:
            best = (float(rel[m]), int(a[m]), int(b[m]))
    return best


def near_pairs(position, radius, lateral_width=None):
    """Every pair closer than 2 max radii along y (numpy, no compilation):
    yields ``(a, b, distance)`` in batches, minimum image in x and z."""
    order = np.argsort(position[:, 1], kind="stable")
    y = position[order, 1]
    reach = 2 * radius.max()
    for k in range(1, len(order)):
        close = (y[k:] - y[:-k]) < reach
        if not close.any():
            return
        a, b = order[:-k][close], order[k:][close]
        dr = position[a] - position[b]
        if lateral_width is not None:
            dr[:, [0, 2]] -= lateral_width * np.round(dr[:, [0, 2]] / lateral_width)
        yield a, b, np.linalg.norm(dr, axis=1)
