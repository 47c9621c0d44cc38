"""Figures, written to files with matplotlib (no screen needed)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def plot_demo(collisions, settle, weight: float, path: Path) -> Path:
    """Left: energy exchange in head-on collisions. Right: a column settling
    under gravity (``weight``: its total weight, N)."""
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    for res in collisions:
        v0 = res.scene.velocity[1, 0] - res.scene.velocity[0, 0]
        e0 = res.total_energy[0]
        a.plot(res.time * 1e6, res.kinetic_energy / e0, label=f"KE, $v_0$ = {v0:.1f} m/s")
        a.plot(res.time * 1e6, res.pair_energy / e0, "--", color=a.lines[-1].get_color(), label="PE")
    a.set_xlabel("time (µs)")
    a.set_ylabel("energy / initial energy")
    a.set_title("Head-on Hertz collision (d = 2 cm)")
    a.legend(fontsize=7)
    b.semilogy(settle.time, settle.kinetic_energy, label="kinetic energy")
    b.set_xlabel("time (s)")
    b.set_ylabel("kinetic energy (J)")
    b.set_title(f"Column settling ({settle.scene.n_particles} grains)")
    c = b.twinx()
    c.plot(settle.time, settle.wall_force / weight, color="C3", label="wall force / weight")
    c.set_ylabel("wall force / weight", color="C3")
    b.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
