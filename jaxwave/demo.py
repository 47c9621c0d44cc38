"""The engine demo: a head-on Hertz collision and a small column settling
under gravity, each compared with what the physics says it must give."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from .material import Material, hertz_collision_time
from .scene import Scene
from .simulate import run

LL_CHONDRITE = dict(youngs_modulus=2.1e10, poisson_ratio=0.25, density=3200.0)


def contact_duration(time, gap):
    """Length (s) of the interval where ``gap`` (T,) < 0, both crossings
    interpolated linearly between records."""
    inside = np.flatnonzero(gap < 0)
    a, b = inside[0], inside[-1]
    t_in = time[a - 1] + (time[a] - time[a - 1]) * gap[a - 1] / (gap[a - 1] - gap[a])
    t_out = time[b] + (time[b + 1] - time[b]) * gap[b] / (gap[b] - gap[b + 1])
    return t_out - t_in


def collision(v0: float = 1.0, radius: float = 0.01):
    """Two equal grains approaching at ``v0`` (m/s): duration vs eq. (1)."""
    mat = Material(**LL_CHONDRITE)
    t_c = float(hertz_collision_time(mat, 2 * radius, v0))
    dt = t_c / 400
    gap0 = 0.05 * v0 * t_c
    scene = Scene(np.array([[0.0, 0.0, 0.0], [2 * radius + gap0, 0.0, 0.0]]), np.full(2, radius),
                  np.array([[v0 / 2, 0, 0], [-v0 / 2, 0, 0]]))
    res = run(scene, mat, dt, 560, trajectory=True)
    gap = res.position[:, 1, 0] - res.position[:, 0, 0] - 2 * radius
    duration = contact_duration(res.time, gap)
    restitution = (res.velocity[-1, 1, 0] - res.velocity[-1, 0, 0]) / v0
    return dict(v0=v0, eq1_collision_time=t_c, measured_duration=duration,
                relative_error=duration / t_c - 1.0, restitution=restitution,
                energy_excursion=float(np.ptp(res.total_energy) / res.total_energy[0])), res


def settling_column(shape=(4, 12, 4), width: float = 0.15, seconds: float = 1.0, seed: int = 0):
    """Grains on a lattice (spacing 1.01 max diameters, random velocities up
    to 1 m/s) settle on the wall under gravity with viscous damping."""
    rng = np.random.default_rng(seed)
    r_min, r_max = 0.01, 0.015
    spacing = 1.01 * 2 * r_max
    axes = [(np.arange(shape[0]) + 0.5) * width / shape[0], r_max * 1.01 + np.arange(shape[1]) * spacing,
            (np.arange(shape[2]) + 0.5) * width / shape[2]]
    pos = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    radius = rng.uniform(r_min, r_max, len(pos))
    speed = rng.uniform(0, 1, len(pos))
    direction = rng.normal(size=pos.shape)
    vel = direction / np.linalg.norm(direction, axis=1, keepdims=True) * speed[:, None]
    mat = Material(**LL_CHONDRITE, damping="coeff_restitution", damping_coefficient=0.5)
    g = 9.81
    scene = Scene(pos, radius, vel, lateral_width=width, wall=True, gravity=g, background_damping=8.0)
    dt = 5e-6
    n = int(seconds / dt) // 1000 * 1000
    res = run(scene, mat, dt, n, record_every=1000)
    weight = float(np.sum(mat.density * 4 / 3 * np.pi * radius**3) * g)
    top = res.scene.position[:, 1] + radius
    bed_height = float(np.sort(top)[-max(1, shape[0] * shape[2]) // 2])
    return dict(n_particles=len(pos), dt=dt, n_steps=n, seconds=seconds,
                final_kinetic_energy_per_grain=float(res.kinetic_energy[-1] / len(pos)),
                wall_force=float(res.wall_force[-1]), weight=weight,
                wall_force_over_weight=float(res.wall_force[-1] / weight),
                packing_fraction=float(np.sum(4 / 3 * np.pi * radius**3) / (width**2 * bed_height)),
                particle_steps_per_second=res.particle_steps_per_second,
                neighbor_path=res.neighbor_path), res


def main(out: Path):
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    rows, collisions = [], []
    for v0 in (0.1, 1.0, 10.0):
        summary, res = collision(v0)
        rows.append(summary)
        collisions.append(res)
    print("Head-on collision of two grains (d = 0.02 m, LL chondrite), undamped:")
    print(f"  {'v0 m/s':>7} {'eq.(1) t_c s':>13} {'measured s':>11} {'error':>9} {'restitution':>12}")
    for r in rows:
        print(f"  {r['v0']:7.2f} {r['eq1_collision_time']:13.4e} {r['measured_duration']:11.4e} "
              f"{r['relative_error']:9.2e} {r['restitution']:12.6f}")
    column, settle = settling_column()
    print(f"\nSettling column: {column['n_particles']} grains, {column['n_steps']} steps of {column['dt']:g} s "
          f"({column['neighbor_path']}, {column['particle_steps_per_second']:.3g} particle-steps/s)")
    print(f"  wall force / weight = {column['wall_force_over_weight']:.4f} (1 at rest); "
          f"KE per grain {column['final_kinetic_energy_per_grain']:.2e} J; "
          f"packing fraction ~{column['packing_fraction']:.3f}")
    summary = dict(collisions=rows, settling_column=column, seconds=time.perf_counter() - start)
    (out / "demo.json").write_text(json.dumps(summary, indent=2))
    from .plot import plot_demo
    figure = plot_demo(collisions, settle, column["weight"], out / "demo.png")
    print(f"\nWrote {out / 'demo.json'} and {figure} in {summary['seconds']:.0f} s")
    return summary

