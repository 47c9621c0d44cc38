"""The engine of a scene: the composed pieces, jitted, cached per structure.

``make_engine(scene, material, spec)`` builds, for the options of an
:class:`EngineSpec`, from the scene's
:class:`~jaxwave.engine.layout.Layout`, a force function (:mod:`jaxwave.engine.forces`),
the group drives (:mod:`jaxwave.engine.groups`), the neighbour rows
(:mod:`jaxwave.engine.neighbors`), velocity Verlet (:mod:`jaxwave.engine.verlet`, with FIRE
from :mod:`jaxwave.engine.fire` for ``scene.minimize``) and an observer
(:mod:`jaxwave.engine.observers`), and returns an :class:`Engine` of pure jitted
functions: ``init(material, particles, rows, body_rows) -> (State,
Record)`` and ``chunk(state, material, particles, n_records) -> (State,
Record)``, a ``lax.scan`` of ``n_records`` records, ``record_every`` steps
each; it is what ``jit``, ``vmap`` and ``jax.grad`` see.
:mod:`jaxwave.engine.loop` drives it from the host. An engine holds compiled
functions only: nothing a run does changes it.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from ..material import Material
from ..scene import Scene
from . import observers
from .fire import fire_fn
from .forces import force_fn
from .groups import drives_fn
from .layout import Layout, Particles, layout_of, masses, particles_of
from .observers import BinSpec
from .neighbors import (GrainRows, RowSpec, allocate_bodies, allocate_grains, bound, clear_cell_list_fns,
                        row_spec)
from .verlet import State, verlet

DTYPES = {"f64": jnp.float64, "f32": jnp.float32}
BATCH = "batch"   # the vmap axis of a batched run


@dataclasses.dataclass(frozen=True, eq=False)
class Engine:
    """The compiled shape of one scene: see the module docstring.

    ``batch_init`` / ``batch_chunk``: the same over a leading batch axis of
    states and particles (``vmap`` named ``BATCH``; one material)."""

    layout: Layout
    rows: RowSpec
    spec: EngineSpec
    init: Callable
    chunk: Callable
    batch_init: Callable
    batch_chunk: Callable

    dt = property(lambda self: self.spec.dt)
    dtype = property(lambda self: self.layout.dtype)
    order = property(lambda self: self.layout.order)

    def particles(self, scene: Scene, binned=None, bin_width: float = 1.0) -> Particles:
        """The scene's per-particle arrays in this engine's order and dtype
        (:func:`jaxwave.engine.layout.particles_of`)."""
        return particles_of(self.layout, scene, binned, bin_width)


_ENGINES: dict = {}
HEIGHT_STEP = 0.01     # m: an engine's domain top is the scene's rounded up to this


def clear_caches():
    """Drop every compiled engine and jax's compiled programs (they are rebuilt
    on demand; results do not change). A process that compiles tens of
    thousands of programs (a test session over many structures) otherwise
    runs into Linux's limit on memory mappings (``vm.max_map_count``, 65530:
    about three per compiled program) and XLA crashes while compiling."""
    _ENGINES.clear()
    clear_cell_list_fns()
    jax.clear_caches()


def engine_top(scene: Scene) -> float:
    """m: the domain top of ``scene``'s engine, the scene's rounded up to ``HEIGHT_STEP``."""
    return math.ceil(scene.height / HEIGHT_STEP - 1e-9) * HEIGHT_STEP


@dataclasses.dataclass(frozen=True)
class EngineSpec:
    """The options an engine is compiled for, besides the scene's structure:
    frozen and hashable, the builder's input and (with the structure) the
    engine cache's key.

    dt: s. record_every: steps per record. trajectory: record positions and
    velocities. precision: "f64" or "f32". skin: neighbour skin, m (None:
    :func:`jaxwave.engine.neighbors.row_spec`'s default). capacity_multiplier:
    the head room of a freshly sized neighbour row. n_bins, binning,
    subtract_control: the bins recorded (n_bins = 0: none; see
    :class:`jaxwave.engine.observers.BinSpec`; a control-subtracting engine
    runs only batched).
    """

    dt: float
    record_every: int = 1
    trajectory: bool = False
    precision: str = "f64"
    skin: float | None = None
    capacity_multiplier: float = 1.25
    n_bins: int = 0
    binning: str = "eulerian"
    subtract_control: bool = False

    def with_bins(self, bins: BinSpec | None) -> EngineSpec:
        """This spec recording the bins of ``bins`` (None: no bins)."""
        if bins is None:
            return dataclasses.replace(self, n_bins=0, binning="eulerian", subtract_control=False)
        return dataclasses.replace(self, n_bins=bins.n_bins, binning=bins.binning,
                                   subtract_control=bins.subtract_control)


def scene_structure(scene: Scene, material: Material) -> tuple[tuple, tuple]:
    """(structure, radii) of ``scene`` under ``material``: what must be equal
    for two scenes to share an engine, and the largest grain and rigid-member
    radii it is built for (:func:`jaxwave.engine.neighbors.bound`; an engine
    built for larger radii holds the contacts of smaller ones)."""
    rigid = scene.rigid_member
    r_grains = scene.radius[~rigid] if (~rigid).any() else scene.radius
    lo = min(0.0, float(scene.position[:, 1].min()))
    span = tuple(np.round(np.ptp(scene.position, axis=0), 6)) if scene.lateral_width is None else None
    structure = (scene.n_particles, scene.group.tobytes(), scene.groups, scene.wall, scene.lateral_width,
                 float(scene.gravity), float(scene.background_damping), engine_top(scene), scene.minimize, lo,
                 span, scene.lateral_bounds, material.damping, material.frictional)
    radii = (bound(float(r_grains.max())), bound(float(scene.radius[rigid].max())) if rigid.any() else 0.0)
    return structure, radii


def make_engine(scene: Scene, material: Material, spec: EngineSpec) -> Engine:
    """The engine of ``scene``'s structure under ``spec`` (see module
    docstring), cached: scenes that differ only in positions, velocities and
    radii (same N, groups, boundaries, largest radius to 3 digits, domain top
    to ``HEIGHT_STEP``, both rounded up) share one compiled engine."""
    structure, radii = scene_structure(scene, material)
    key = (structure, radii, spec)
    if key not in _ENGINES:
        _ENGINES[key] = build_engine(scene.with_height(engine_top(scene)), material, spec)
    return _ENGINES[key]


def observer_of(layout: Layout, spec: EngineSpec) -> Callable:
    """The observer of a run: energies, contact loads and strain, plus bins
    (``spec.n_bins`` > 0) and the trajectory."""
    chosen = [observers.energies(layout), observers.contact_loads(layout)]
    if spec.n_bins:
        chosen.append(observers.bins(layout, spec.n_bins, spec.binning, BATCH if spec.subtract_control else None))
    if spec.trajectory:
        chosen.append(observers.trajectory(layout))
    return observers.observer(spec.dt, *chosen)


def build_engine(scene: Scene, material: Material, spec: EngineSpec) -> Engine:
    """An uncached :func:`make_engine`."""
    layout = layout_of(scene, material, DTYPES[spec.precision])
    rows = row_spec(layout, scene, spec.skin, spec.capacity_multiplier)
    dt = spec.dt
    drives = drives_fn(layout)
    steer = None
    if layout.minimize:
        steer = fire_fn(jnp.asarray((layout.group == 0)[:, None]), drives.slab_mask, layout.dtype)
    init_fn, step_fn = verlet(layout, force_fn(layout, dt), drives, rows, dt, steer)
    init, chunk = recorded(layout, init_fn, step_fn, observer_of(layout, spec), spec.record_every)

    def batch_chunk(state, material, p, n_records):
        return jax.vmap(functools.partial(chunk, n_records=n_records, axis_name=BATCH), in_axes=(0, None, 0),
                        axis_name=BATCH)(state, material, p)

    return Engine(layout, rows, spec, jax.jit(init),
                  jax.jit(chunk, static_argnames=("n_records", "axis_name", "remat")),
                  jax.jit(jax.vmap(init, in_axes=(None, 0, 0, 0 if layout.n_bodies else None), axis_name=BATCH)),
                  jax.jit(batch_chunk, static_argnames=("n_records",)))


def recorded(layout: Layout, init_fn, step_fn, observe, record_every: int):
    """``init(material, p, rows, body_rows) -> (State, Record)`` and
    ``chunk(state, material, p, n_records, axis_name=None, remat=False) ->
    (State, Record)``: records every ``record_every`` steps (only the
    recorded steps evaluate energies). ``remat``: reverse mode keeps one
    state per record and recomputes the record's steps (``jax.checkpoint``)."""
    def init(material: Material, p: Particles, grain_rows: GrainRows, body_rows):
        m = masses(layout, material, p)
        state, c = init_fn(material, p, m, grain_rows, body_rows)
        return state, observe(state, c, p, m)

    def chunk(state: State, material: Material, p: Particles, n_records: int, axis_name: str | None = None,
              remat: bool = False):
        m = masses(layout, material, p)

        def one_record(s, _):
            if record_every > 1:
                s, _ = jax.lax.scan(lambda s, _: (step_fn(s, material, p, m, False, axis_name)[0], None), s, None,
                                    length=record_every - 1)
            s, c = step_fn(s, material, p, m, True, axis_name)
            return s, observe(s, c, p, m)

        return jax.lax.scan(jax.checkpoint(one_record) if remat else one_record, state, None, length=n_records)

    return init, chunk


def allocate_neighbors(engine: Engine, position, radius, capacity: int | None = None, extra: int = 0) -> GrainRows:
    """Grain rows sized for ``position`` (:func:`jaxwave.engine.neighbors.allocate_grains`)."""
    return allocate_grains(engine.rows, position, radius, capacity, extra)


def allocate_body_rows(engine: Engine, position, pool: int | None = None, width: int | None = None):
    """Rigid-body member rows (None without bodies; :func:`jaxwave.engine.neighbors.allocate_bodies`)."""
    return allocate_bodies(engine.rows, position, pool, width)
