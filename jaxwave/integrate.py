"""Velocity Verlet (as LAMMPS ``nve/sphere``) for a scene, as a pure step.

``make_engine(scene, material, dt, ...)`` returns an :class:`Engine`: the
static layout of the scene (grains first, then rigid-body members), its
neighbour functions, and the pure functions ``init(material)`` and
``chunk(state, material, n_records)``. ``chunk`` is a ``lax.scan`` of
``n_records`` records, ``record_every`` steps each; it is what ``jit``,
``vmap`` and ``jax.grad`` see. :func:`jaxwave.run` drives it from the host.

One step, with F(t) known from the previous step:
    v(t + dt/2) = v(t) + dt/2 F(t)/m;  x(t + dt) = x(t) + dt v(t + dt/2)
    drives and bodies set their members; the neighbour rows update
    F(t + dt) from x(t + dt) and v(t + dt/2) (dashpots, friction)
    v(t + dt) = v(t + dt/2) + dt/2 F(t + dt)/m
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from .forces import Contacts, Terms, contact_forces
from .material import Material
from .observe import Bins, bin_index, bin_observables
from .neighbors import (BodyPairs, GrainRows, allocate_body_pairs, allocate_grain_rows, grain_neighbor_fns,
                        rebuild_body_pairs, rebuild_grain_rows, remap_history, update_body_pairs,
                        update_grain_rows)
from .scene import Kinematic, Scene, Slab
from .space import column_space, wrap

DTYPES = {"f64": jnp.float64, "f32": jnp.float32}
FIRE_ALPHA, FIRE_SHRINK, FIRE_DELAY = 0.1, 0.99, 5   # FIRE (Bitzek et al. 2006), fixed dt
ERROR_NAN, ERROR_ESCAPED = 1, 2   # State.error kinds (0: none)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class State:
    """Everything that evolves, in the engine's internal particle order.

    position, velocity, force: (N, 3) m, m/s, N. angular_velocity, torque:
    (N, 3) rad/s, N m (None without friction). history: (n_grains, K, 3) and
    wall_history (n_grains, 3), body_history (M, K_b, 3): Mindlin
    displacements, m (None without friction). body_offset, body_velocity:
    (B, 3) displacement of each rigid body from its start and its velocity;
    body_force: (B, 3) total force on each body, N. fire: (2,) FIRE mixing
    alpha and steps since the last uphill step (None without ``minimize``).
    step: steps taken. error: (3,) int32 ``[first bad step or -1, particle, kind]``.
    """

    position: jax.Array
    velocity: jax.Array
    force: jax.Array
    angular_velocity: jax.Array | None
    torque: jax.Array | None
    history: jax.Array | None
    wall_history: jax.Array | None
    body_history: jax.Array | None
    body_offset: jax.Array
    body_velocity: jax.Array
    body_force: jax.Array
    neighbors: GrainRows
    body_pairs: BodyPairs | None
    fire: jax.Array | None
    step: jax.Array
    error: jax.Array


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Record:
    """One record (a time slice); stacked over time by ``lax.scan``."""

    time: jax.Array
    kinetic_energy: jax.Array
    rotational_energy: jax.Array
    pair_energy: jax.Array
    wall_energy: jax.Array
    gravitational_energy: jax.Array
    wall_force: jax.Array        # () normal force of the grains on the wall, N
    body_force: jax.Array        # (B,) y force of the grains on each rigid body, N
    max_strain: jax.Array        # () largest overlap / R_eff of any contact
    bins: Bins | None = None
    position: jax.Array | None = None
    velocity: jax.Array | None = None
    angular_velocity: jax.Array | None = None


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Particles:
    """Per-particle inputs of a scene in the engine's order (traced, so one
    compiled engine serves every scene of the same structure)."""

    radius: jax.Array            # (N,) m
    volume: jax.Array            # (N,) m^3
    reference: jax.Array         # (N, 3) m: start positions (drives and bodies move from here)
    velocity: jax.Array          # (N, 3) m/s at the start
    angular_velocity: jax.Array  # (N, 3) rad/s at the start
    drives: tuple                # per group: (params, release time s) of its Kinematic drive
    binned: jax.Array            # (N,) bool: counted in the observation bins
    bin_width: jax.Array         # () m


@dataclasses.dataclass(frozen=True, eq=False)
class Engine:
    """The compiled shape of one scene: see the module docstring."""

    terms: Terms
    dt: float
    dtype: object
    record_every: int
    trajectory: bool
    n_bins: int
    order: np.ndarray            # internal index -> user index
    cutoff: float
    skin: float
    body_reach: float
    neighbor_fns: object
    displacement: Callable
    init: Callable               # jitted (material, particles, rows, body_rows) -> (State, Record)
    chunk: Callable              # jitted (state, material, particles, n_records=) -> (State, Record)
    forces: Callable             # (state_like, material, particles, mass, with_energy) -> Contacts
    rows: dict = dataclasses.field(default_factory=dict)   # row templates of the last good run

    def particles(self, scene: Scene, binned=None, bin_width: float = 1.0) -> Particles:
        """The scene's per-particle arrays in this engine's order and dtype;
        ``binned``: (N,) bool, the particles the bins count (default none)."""
        o, d = self.order, self.dtype
        drives = tuple((jnp.asarray(spec.params if spec.takes_params else (), d),
                        jnp.asarray(np.inf if spec.release is None else spec.release, d)) for spec in scene.groups)
        binned = np.zeros(len(o), bool) if binned is None else np.asarray(binned, bool)
        return Particles(jnp.asarray(scene.radius[o], d), jnp.asarray(4.0 / 3.0 * np.pi * scene.radius[o] ** 3, d),
                         jnp.asarray(scene.position[o], d), jnp.asarray(scene.velocity[o], d),
                         jnp.asarray(scene.angular_velocity[o], d), drives,
                         jnp.asarray(binned[o]), jnp.asarray(bin_width, d))


def _groups_layout(scene: Scene, order):
    """Per-particle anchors in internal order: anchor 0 = none, g = group g."""
    group = scene.group[order]
    prescribed = np.zeros((len(order), 3), bool)
    for g, spec in enumerate(scene.groups, start=1):
        axes = [("xyz").index(a) for a in spec.axes]
        prescribed[np.ix_(group == g, axes)] = True
    return group, prescribed


_ENGINES: dict = {}


def make_engine(scene: Scene, material: Material, dt: float, *, record_every: int = 1,
                trajectory: bool = False, n_bins: int = 0, precision: str = "f64", skin: float | None = None,
                capacity_multiplier: float = 1.25) -> Engine:
    """The engine of ``scene``'s structure (see module docstring), cached:
    scenes that differ only in positions, velocities and radii (same N,
    groups, boundaries, largest radius) share one compiled engine."""
    rigid = scene.rigid_member
    r_grains = scene.radius[~rigid] if (~rigid).any() else scene.radius
    lo = min(0.0, float(scene.position[:, 1].min()))
    span = tuple(np.round(np.ptp(scene.position, axis=0), 6)) if scene.lateral_width is None else None
    key = (scene.n_particles, scene.group.tobytes(), scene.groups, scene.wall, scene.lateral_width,
           float(scene.gravity), float(scene.background_damping), float(scene.height), scene.minimize, lo, span,
           float(r_grains.max()), float(scene.radius[rigid].max()) if rigid.any() else 0.0,
           material.damping, material.frictional, float(dt), record_every, trajectory, n_bins, precision, skin,
           capacity_multiplier)
    if key not in _ENGINES:
        _ENGINES[key] = _build_engine(scene, material, dt, record_every, trajectory, n_bins, precision, skin,
                                      capacity_multiplier)
    return _ENGINES[key]


def _build_engine(scene: Scene, material: Material, dt: float, record_every: int, trajectory: bool,
                  n_bins: int, precision: str, skin: float | None, capacity_multiplier: float) -> Engine:
    dtype = DTYPES[precision]
    rigid = scene.rigid_member
    # Internal order: free grains, driven grains, rigid-body members. The
    # anchored particles (every group) are then one contiguous tail.
    order = np.argsort(np.where(rigid, 2, np.where(scene.group != 0, 1, 0)), kind="stable")
    n_grains = int(np.sum(~rigid))
    n_free = int(np.sum(scene.group == 0))
    slab_ids = [g for g, s in enumerate(scene.groups, start=1) if isinstance(s, Slab)]
    body_ids = [g for g, s in enumerate(scene.groups, start=1) if s.rigid]
    terms = Terms(n_grains=n_grains, n_bodies=len(body_ids), wall=scene.wall,
                  frictional=material.frictional, damped=material.damping is not None)
    group, prescribed = _groups_layout(scene, order)
    radius_np = scene.radius[order]
    r_max = float(radius_np[:n_grains].max()) if n_grains else float(radius_np.max())
    skin = 0.1 * 2 * r_max if skin is None else float(skin)
    cutoff = 2 * r_max + skin
    body_reach = (float(radius_np[n_grains:].max()) + r_max + skin) if terms.n_bodies else 0.0
    displacement, shift = column_space(scene.lateral_width)
    width = scene.lateral_width
    lo = min(0.0, float(scene.position[:, 1].min()))
    if width is None:
        span = np.ptp(scene.position, axis=0) + 2 * cutoff
        box = np.array([span[0], scene.height - lo, span[2]])
    else:
        box = np.array([width, scene.height - lo, width])
    neighbor_fns = grain_neighbor_fns(displacement, box, cutoff, skin, capacity_multiplier)

    tail_group = jnp.asarray(group[n_free:])
    tail_prescribed = jnp.asarray(prescribed[n_free:])
    free = jnp.asarray((group == 0)[:, None])
    body_of_member = np.array([body_ids.index(g) for g in group[n_grains:]], dtype=np.int32)
    body_index = np.full(len(scene.groups) + 1, -1)
    for b, g in enumerate(body_ids):
        body_index[g] = b
    slab_mass_given = {g: scene.groups[g - 1].mass for g in slab_ids}
    gravity, gamma = float(scene.gravity), float(scene.background_damping)

    def masses(material, p: Particles):
        m = material.density * p.volume
        for g, given in slab_mass_given.items():
            if given is not None:
                members = group == g
                m = jnp.where(jnp.asarray(members), given / members.sum(), m)
        return m

    def body_masses(m):
        return jax.ops.segment_sum(m[n_grains:], jnp.asarray(body_of_member), num_segments=len(body_ids))

    moved_by_force = np.array([g in slab_ids for g in body_ids], float)   # kinematic bodies: 1/M = 0

    def member_inverse_mass(m):
        member_body = jnp.asarray(body_of_member)
        return jnp.asarray(moved_by_force, dtype)[member_body] / body_masses(m)[member_body]

    def anchors(p: Particles, state_offset, state_velocity, t):
        """Offsets and velocities (G + 1, 3) of every group at time t."""
        offs, vels = [jnp.zeros(3, dtype)], [jnp.zeros(3, dtype)]
        for g, spec in enumerate(scene.groups, start=1):
            if isinstance(spec, Kinematic):
                params = p.drives[g - 1][0]
                path = ((lambda s, spec=spec, params=params: spec.displacement(s, params)) if spec.takes_params
                        else spec.displacement)
                d, v = jax.jvp(lambda s, path=path: jnp.asarray(path(s), dtype), (t,), (jnp.ones_like(t),))
                offs.append(d)
                vels.append(v)
            else:
                b = body_index[g]
                offs.append(state_offset[b])
                vels.append(state_velocity[b])
        return jnp.stack(offs), jnp.stack(vels)

    def external_force(t):
        f = []
        for g in body_ids:
            spec = scene.groups[g - 1]
            if isinstance(spec, Slab):
                value = spec.force(t) if callable(spec.force) else spec.force
                f.append(jnp.asarray([0.0, value, 0.0], dtype))
            else:
                f.append(jnp.zeros(3, dtype))
        return jnp.stack(f) if f else jnp.zeros((0, 3), dtype)

    def prescribed_at(p: Particles, t):
        """(N - n_free, 3) bool: the axes of the anchored tail (the particles
        of every group) prescribed at time t (drives end at their release)."""
        held = jnp.stack([jnp.asarray(True)] + [t <= release for _, release in p.drives])
        return tail_prescribed & held[tail_group][:, None]

    def on_tail(x, update):
        """``x`` (N, ...) with its anchored tail replaced by ``update(tail)``."""
        return jnp.concatenate([x[:n_free], update(x[n_free:])]) if n_free < len(order) else x

    def apply_anchors(p: Particles, position, velocity, offs, vels, t):
        now = prescribed_at(p, t)
        anchored = wrap(p.reference[n_free:] + offs[tail_group], width)
        return (on_tail(position, lambda x: jnp.where(now, anchored, x)),
                on_tail(velocity, lambda v: jnp.where(now, vels[tail_group], v)))

    def stop_spin(p: Particles, omega, t):
        """Driven and rigid members do not rotate."""
        held = prescribed_at(p, t).any(-1, keepdims=True)
        return on_tail(omega, lambda w: jnp.where(held, 0.0, w))

    def forces(state_like, material, p: Particles, m, with_energy):
        position, velocity, omega, history, wall_history, body_history, rows, body_idx = state_like
        return contact_forces(material, dt, terms, position, velocity, omega, p.radius, m, rows,
                              history, wall_history, body_idx, body_history,
                              member_inverse_mass(m) if terms.n_bodies else None,
                              width, with_energy)

    def total_force(c: Contacts, velocity, m, t):
        """Contact + gravity + background damping on particles, and on bodies."""
        f = c.force
        if gravity:
            f = f - (m * gravity)[:, None] * jnp.asarray([0.0, 1.0, 0.0], dtype)
        if gamma:
            f = f - jnp.where(free, gamma * m[:, None] * velocity, 0.0)
        if terms.n_bodies:
            body_f = jax.ops.segment_sum(f[n_grains:], jnp.asarray(body_of_member),
                                         num_segments=len(body_ids)) + external_force(t)
        else:
            body_f = jnp.zeros((0, 3), dtype)
        return f, body_f

    slab_mask = jnp.asarray([[0.0, 1.0, 0.0] if g in slab_ids else [0.0, 0.0, 0.0] for g in body_ids],
                            dtype).reshape(-1, 3)

    def fire(state: State, velocity, f, body_velocity, body_f, m, mb):
        """FIRE: steer the free velocities towards the accelerations; stop
        everything after an uphill step (power < 0)."""
        a = jnp.where(free, f / m[:, None], 0.0)
        v = jnp.where(free, velocity, 0.0)
        a_b = slab_mask * body_f / (mb[:, None] if terms.n_bodies else 1.0)
        v_b = slab_mask * body_velocity
        power = jnp.sum(f * v) + jnp.sum(body_f * v_b)
        v_norm = jnp.sqrt(jnp.sum(v**2) + jnp.sum(v_b**2))
        a_norm = jnp.sqrt(jnp.sum(a**2) + jnp.sum(a_b**2))
        alpha, since = state.fire[0], state.fire[1]
        mix = alpha * v_norm / jnp.where(a_norm > 0, a_norm, 1.0)
        downhill = power > 0
        keep = jnp.where(downhill, 1.0 - alpha, 0.0)
        velocity = jnp.where(free, keep * velocity + jnp.where(downhill, mix, 0.0) * a, velocity)
        body_velocity = jnp.where(slab_mask > 0, keep * body_velocity + jnp.where(downhill, mix, 0.0) * a_b,
                                  body_velocity)
        since = jnp.where(downhill, since + 1, 0.0)
        alpha = jnp.where(downhill, jnp.where(since > FIRE_DELAY, alpha * FIRE_SHRINK, alpha), FIRE_ALPHA)
        return velocity, body_velocity, jnp.stack([alpha, since])

    def step(state: State, material, p: Particles, m, with_energy, axis_name=None):
        t = (state.step + 1).astype(dtype) * dt
        inertia = 0.4 * m * p.radius**2
        v_half = state.velocity + (0.5 * dt) * state.force / m[:, None]
        position = shift(state.position, v_half * dt)
        omega = None
        if terms.frictional:
            omega = stop_spin(p, state.angular_velocity + (0.5 * dt) * state.torque / inertia[:, None], t)
        mb = body_masses(m) if terms.n_bodies else None
        body_v_half = state.body_velocity + slab_mask * (0.5 * dt) * state.body_force / (
            mb[:, None] if terms.n_bodies else 1.0)
        body_offset = state.body_offset + slab_mask * body_v_half * dt
        offs, vels = anchors(p, body_offset, body_v_half, t)
        position, v_half = apply_anchors(p, position, v_half, offs, vels, t)

        neighbors, rebuilt = update_grain_rows(state.neighbors, position[:n_grains], p.radius[:n_grains],
                                               skin, displacement, axis_name)
        history = state.history
        if terms.frictional:
            history = jax.lax.cond(rebuilt, lambda h: remap_history(state.neighbors.idx, neighbors.idx, h,
                                                                    n_grains), lambda h: h, history)
        body_pairs, body_history = state.body_pairs, state.body_history
        if terms.n_bodies:
            body_pairs, rebuilt = update_body_pairs(state.body_pairs, displacement, position[:n_grains],
                                                    position[n_grains:], body_reach, skin, axis_name)
            if terms.frictional:
                body_history = jax.lax.cond(
                    rebuilt, lambda h: remap_history(state.body_pairs.idx, body_pairs.idx, h, n_grains),
                    lambda h: h, body_history)
        c = forces((position, v_half, omega, history, state.wall_history, body_history, neighbors,
                    body_pairs.idx if terms.n_bodies else None), material, p, m, with_energy)
        f, body_f = total_force(c, v_half, m, t)
        velocity = v_half + (0.5 * dt) * f / m[:, None]
        body_velocity = body_v_half + slab_mask * (0.5 * dt) * body_f / (mb[:, None] if terms.n_bodies else 1.0)
        fire_state = None
        if scene.minimize:
            velocity, body_velocity, fire_state = fire(state, velocity, f, body_velocity, body_f, m, mb)
        _, vels = anchors(p, body_offset, body_velocity, t)
        position, velocity = apply_anchors(p, position, velocity, offs, vels, t)
        torque = None
        if terms.frictional:
            omega = stop_spin(p, omega + (0.5 * dt) * c.torque / inertia[:, None], t)
            torque = c.torque

        # A NaN anywhere reaches y within a step (forces couple the axes); a
        # comparison with NaN is False, so one test catches both faults.
        y = position[:, 1]
        bad = ~((y <= scene.height) & ((y >= 0) if terms.wall else True))
        first = jnp.argmax(bad)
        kind = jnp.where(jnp.isnan(y[first]), ERROR_NAN, ERROR_ESCAPED)
        new_error = jnp.stack([state.step + 1, first, kind])
        error = jnp.where((state.error[0] < 0) & jnp.any(bad), new_error.astype(jnp.int32), state.error)

        new = State(position, velocity, f, omega, torque, c.history, c.wall_history, c.body_history,
                    body_offset, body_velocity, body_f, neighbors, body_pairs, fire_state, state.step + 1, error)
        return new, c

    def record(state: State, c: Contacts, p: Particles, m) -> Record:
        ke = 0.5 * jnp.sum(m * jnp.sum(state.velocity**2, -1))
        rke = (0.5 * jnp.sum(0.4 * m * p.radius**2 * jnp.sum(state.angular_velocity**2, -1))
               if terms.frictional else jnp.zeros((), dtype))
        pe = jnp.sum(c.pair_energy)
        we = jnp.sum(c.wall_energy) if terms.wall else jnp.zeros((), dtype)
        ge = gravity * jnp.sum(m * state.position[:, 1]) if gravity else jnp.zeros((), dtype)
        extra = {}
        if trajectory:
            extra = dict(position=state.position, velocity=state.velocity,
                         angular_velocity=(state.angular_velocity if terms.frictional
                                           else jnp.zeros_like(state.velocity)))
        body_contact = (jax.ops.segment_sum(c.force[n_grains:, 1], jnp.asarray(body_of_member),
                                            num_segments=len(body_ids))
                        if terms.n_bodies else jnp.zeros((0,), dtype))
        if n_bins:
            extra["bins"] = bin_observables(
                bin_index(state.position[:, 1], p.binned, p.bin_width, n_bins), n_bins, m, 0.4 * m * p.radius**2,
                state.velocity, state.angular_velocity, c.pair_energy, c.wall_energy if terms.wall else None,
                c.virial, p.bin_width * (width**2 if width else np.nan))
        return Record(state.step.astype(dtype) * dt, ke, rke, pe, we, ge, c.wall_force,
                      body_contact, c.max_strain, **extra)

    def chunk(state: State, material: Material, p: Particles, n_records: int, axis_name: str | None = None,
              remat: bool = False):
        """``n_records`` records; ``remat``: reverse mode keeps one state per
        record and recomputes the record's steps (``jax.checkpoint``)."""
        m = masses(material, p)

        def one_record(s, _):
            if record_every > 1:
                s, _ = jax.lax.scan(lambda s, _: (step(s, material, p, m, False, axis_name)[0], None), s, None,
                                    length=record_every - 1)
            s, c = step(s, material, p, m, True, axis_name)
            return s, record(s, c, p, m)

        return jax.lax.scan(jax.checkpoint(one_record) if remat else one_record, state, None, length=n_records)

    def init(material: Material, p: Particles, neighbors, body_pairs: BodyPairs | None) -> tuple[State, Record]:
        """State at t = 0 (forces evaluated) and its record."""
        m = masses(material, p)
        position = p.reference
        velocity = p.velocity
        n_b = len(body_ids)
        zeros_b = jnp.zeros((n_b, 3), dtype)
        # Slabs start with their members' mean velocity along y.
        body_velocity = zeros_b
        for b, g in enumerate(body_ids):
            if g in slab_ids:
                members = jnp.asarray(group == g)
                body_velocity = body_velocity.at[b, 1].set(jnp.sum(jnp.where(members, velocity[:, 1], 0.0))
                                                           / members.sum())
        offs, vels = anchors(p, zeros_b, body_velocity, jnp.zeros((), dtype))
        position, velocity = apply_anchors(p, position, velocity, offs, vels, jnp.zeros((), dtype))
        omega = history = wall_history = body_history = None
        if terms.frictional:
            omega = stop_spin(p, p.angular_velocity, jnp.zeros((), dtype))
            history = jnp.zeros((n_grains, neighbors.idx.shape[1], 3), dtype)
            wall_history = jnp.zeros((n_grains, 3), dtype)
            if terms.n_bodies:
                body_history = jnp.zeros(body_pairs.idx.shape + (3,), dtype)
        c = forces((position, velocity, omega, history, wall_history, body_history, neighbors,
                    body_pairs.idx if terms.n_bodies else None), material, p, m, True)
        # Contacts start with no tangential history: do not keep the increment.
        c = c._replace(history=history, wall_history=wall_history, body_history=body_history)
        f, body_f = total_force(c, velocity, m, jnp.zeros((), dtype))
        state = State(position, velocity, f, omega, c.torque if terms.frictional else None, c.history,
                      c.wall_history, c.body_history, zeros_b, body_velocity, body_f, neighbors,
                      body_pairs, jnp.asarray([FIRE_ALPHA, 0.0], dtype) if scene.minimize else None,
                      jnp.zeros((), jnp.int32), jnp.asarray([-1, 0, 0], jnp.int32))
        return state, record(state, c, p, m)

    return Engine(terms, float(dt), dtype, record_every, trajectory, n_bins, order, cutoff, skin, body_reach,
                  neighbor_fns, displacement, jax.jit(init),
                  jax.jit(chunk, static_argnames=("n_records", "axis_name", "remat")), forces)


def allocate_neighbors(engine: Engine, position, radius, capacity: int | None = None,
                       extra: int = 0, fresh: bool = False) -> GrainRows:
    """The grain rows for ``position``. ``capacity`` forces the row width; a
    width that is too small flags overflow (and the run reallocates). Without
    ``capacity``, ``extra`` or ``fresh``, the rows of the engine's last good
    run are rebuilt in place (same shapes: the compiled engine is reused)."""
    n = engine.terms.n_grains
    if capacity is None and not extra and not fresh and "grains" in engine.rows:
        if "rebuild_grains" not in engine.rows:
            engine.rows["rebuild_grains"] = jax.jit(
                lambda t, x, r: rebuild_grain_rows(t, x, r, engine.skin, engine.displacement))
        return engine.rows["rebuild_grains"](engine.rows["grains"], position[:n], radius[:n])
    return allocate_grain_rows(engine.neighbor_fns, position[:n], radius[:n], engine.skin,
                               engine.displacement, width=capacity, extra=extra)


def allocate_body_rows(engine: Engine, position, pool=None, width=None, fresh: bool = False):
    """The rigid-body member rows (None without bodies); see
    :func:`allocate_neighbors` for the reuse of the last good run's shapes."""
    if not engine.terms.n_bodies:
        return None
    n = engine.terms.n_grains
    if pool is None and width is None and not fresh and "bodies" in engine.rows:
        if "rebuild_bodies" not in engine.rows:
            engine.rows["rebuild_bodies"] = jax.jit(
                lambda t, g, m: rebuild_body_pairs(t, engine.displacement, g, m, engine.body_reach))
        return engine.rows["rebuild_bodies"](engine.rows["bodies"], position[:n], position[n:])
    return allocate_body_pairs(engine.displacement, position[:n], position[n:], engine.body_reach,
                               pool=pool, width=width)
