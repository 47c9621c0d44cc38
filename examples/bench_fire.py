"""jaxwave's FIRE against jax-md's, on the same relaxation, side by side.

Both settle the same random packing of ``--n`` grains (a dense packing
from :func:`jaxwave.random_packing.random_packing`, squeezed along the column axis
by ``--squeeze``) onto a wall under gravity, with Hertz contacts of the LL
chondrite, periodic in x and z, until no grain's net force exceeds
``--tolerance`` of its weight. They differ in the minimiser only:

* jaxwave: ``Scene(minimize=True)``: the engine's velocity-Verlet step at a
  fixed dt with FIRE steering (``jaxwave.engine.fire``), the engine's rows and
  forces;
* jax-md: ``jax_md.minimize.fire_descent`` on the potential energy (Hertz,
  (8/15) E* sqrt(R*) overlap^(5/2) per pair and per grain on the wall,
  plus m g y) over jax-md neighbour lists, its dt
  adapting between ``dt_start`` = dt and ``dt_max`` = ``--dt-max`` x dt
  (1: the engine's fixed dt, the largest a DEM run is stable at).

The net force is the gradient of that one potential at the positions each
reaches, so the two are judged by one yardstick. Prints the steps each takes to bring the largest net force below 1,
0.1 and ``--tolerance`` weights, its wall seconds (compilation included)
and its time per step after the first chunk.

    python examples/bench_fire.py [--n 800] [--squeeze 0.99] [--dt-max 1,2,4]
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np
from jax_md import minimize, partition

import jaxwave as jw
from jaxwave.material import Material, effective_modulus, hertz_collision_time
from jaxwave.random_packing import fire_steps, random_packing
from jaxwave.scene import Scene
from jaxwave.engine.space import column_space

jax.config.update("jax_enable_x64", True)
WIDTH = 0.15   # m
GRAVITY = 9.81  # m/s^2
CHUNK = 500    # steps between convergence checks


def residual_fn(radius, material):
    """Largest |net force| / weight of any grain, from positions (N, 3) m."""
    n = len(radius)
    energy = potential_fn(radius, material, n)
    fns = partition.neighbor_list(column_space(WIDTH)[0], jnp.asarray([WIDTH, 1.0, WIDTH]), 2.2 * radius.max(),
                                  format=partition.Dense, capacity_multiplier=2.0, disable_cell_list=True)
    weight = 4.0 / 3.0 * np.pi * radius**3 * material.density * GRAVITY

    def residual(position):
        x = jnp.asarray(position)
        f = -jax.grad(energy)(x, fns.allocate(x))
        return float(jnp.max(jnp.linalg.norm(f, axis=1) / weight))
    return residual


def relax_jaxwave(position, radius, material, dt, residual, tolerance, max_steps):
    """[(steps, residual, wall s)] after each chunk of jaxwave's FIRE."""
    def scene_at(x, v=None):
        return Scene(x, radius, v, lateral_width=WIDTH, wall=True, gravity=GRAVITY, minimize=True,
                     height=float(position[:, 1].max() + 20 * radius.max()))
    scene = scene_at(position)
    start, steps, rows, log = time.perf_counter(), 0, None, []
    while steps < max_steps:
        res = jw.run(scene, material, dt, CHUNK, record_every=CHUNK, rows=rows)
        rows, steps = res.rows, steps + CHUNK
        scene = scene_at(np.asarray(res.scene.position), np.asarray(res.scene.velocity))
        log.append((steps, residual(res.scene.position), time.perf_counter() - start))
        if log[-1][1] < tolerance:
            break
    return log


def potential_fn(radius, material, n):
    """Hertz pair and wall energy plus gravity's (J) of positions over jax-md neighbours."""
    displacement, _ = column_space(WIDTH)
    e_star = float(effective_modulus(material))
    r = jnp.asarray(radius)

    def energy(x, neighbor):
        j = neighbor.idx
        valid = j < n
        jj = jnp.where(valid, j, 0)
        dr = displacement(x[:, None, :], x[jj])
        gap = jnp.where(valid, r[:, None] + r[jj] - jnp.sqrt(jnp.sum(dr * dr, -1) + 1e-30), 0.0)
        r_eff = r[:, None] * r[jj] / (r[:, None] + r[jj])
        # each pair appears twice in the rows: half of (8/15) E* sqrt(R*) overlap^(5/2)
        pairs = jnp.sum(4.0 / 15.0 * e_star * jnp.sqrt(r_eff) * jnp.maximum(gap, 0.0) ** 2.5)
        wall = jnp.sum(8.0 / 15.0 * e_star * jnp.sqrt(r) * jnp.maximum(r - x[:, 1], 0.0) ** 2.5)
        return pairs + wall + jnp.sum(mass * GRAVITY * x[:, 1])
    mass = jnp.asarray(4.0 / 3.0 * np.pi * radius**3 * material.density)
    return energy


def relax_jax_md(position, radius, material, dt, dt_max, residual, tolerance, max_steps):
    """[(steps, residual, wall s)] after each chunk of jax-md's FIRE."""
    n = len(radius)
    displacement, shift = column_space(WIDTH)
    cutoff = 2.2 * radius.max()
    box = jnp.asarray([WIDTH, position[:, 1].max() + 4 * cutoff, WIDTH])
    fns = partition.neighbor_list(displacement, box, cutoff, dr_threshold=0.2 * radius.max(),
                                  capacity_multiplier=1.5)
    init_fn, apply_fn = minimize.fire_descent(potential_fn(radius, material, n), shift, dt_start=dt,
                                              dt_max=dt_max * dt)
    mass = jnp.asarray(4.0 / 3.0 * np.pi * radius**3 * material.density)[:, None]

    chunk = jax.jit(fire_steps(apply_fn, CHUNK))

    start, steps, log = time.perf_counter(), 0, []
    x = jnp.asarray(position)
    neighbor = fns.allocate(x)
    state = init_fn(x, mass=mass, neighbor=neighbor)
    while steps < max_steps:
        new_state, new_neighbor = jax.block_until_ready(chunk(state, neighbor))
        if new_neighbor.did_buffer_overflow:
            neighbor = fns.allocate(state.position)
            continue
        state, neighbor, steps = new_state, new_neighbor, steps + CHUNK
        log.append((steps, residual(state.position), time.perf_counter() - start))
        if log[-1][1] < tolerance:
            break
    return log


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--n", type=int, default=800)
    parser.add_argument("--squeeze", type=float, default=0.99, help="y positions scaled by this")
    parser.add_argument("--tolerance", type=float, default=1e-2, help="largest |net force| / weight")
    parser.add_argument("--dt-max", default="1,2,4", help="jax-md's dt_max over dt, comma-separated")
    parser.add_argument("--max-steps", type=int, default=50_000)
    args = parser.parse_args()
    material = Material(2.1e10, 0.25, 3200.0)   # LL chondrite, elastic
    position, radius = random_packing(args.n, WIDTH, seed=1)
    position = position * np.array([1.0, args.squeeze, 1.0]) + np.array([0.0, radius.max(), 0.0])
    dt = float(hertz_collision_time(material, 2 * radius.min(), 1.0)) / 50
    residual = residual_fn(radius, material)
    print(f"{args.n} grains squeezed by {args.squeeze}: largest |net force| {residual(position):.3g} weights; "
          f"dt = {dt:.3g} s; converged below {args.tolerance:g} weights")
    levels = (1.0, 0.1, args.tolerance)
    print("| minimiser | " + " | ".join(f"steps to < {x:g} W" for x in levels)
          + " | final residual, W | wall s | ms per step |")
    print("|---|" + "---|" * (len(levels) + 3))
    cases = [("jaxwave fixed dt", lambda: relax_jaxwave(position, radius, material, dt, residual, args.tolerance,
                                                         args.max_steps))]
    for f in (float(x) for x in args.dt_max.split(",")):
        cases.append((f"jax-md dt_max = {f:g} dt", lambda f=f: relax_jax_md(
            position, radius, material, dt, f, residual, args.tolerance, args.max_steps)))
    for label, relax in cases:
        log = relax()
        reached = [next((str(n) for n, r, _ in log if r < x), "-") for x in levels]
        steps, last, wall = log[-1]
        per_step = (wall - log[0][2]) / max(steps - CHUNK, 1) * 1e3
        print(f"| {label} | " + " | ".join(reached) + f" | {last:.3g} | {wall:.1f} | {per_step:.3f} |", flush=True)


if __name__ == "__main__":
    main()
