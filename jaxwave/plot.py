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


def plot_energies(res, path: Path) -> Path:
    """Paper Fig. 3: the bed's energies (sums over the bins) against time."""
    b = res.bins
    tke, rke, ippe, wppe = (x.sum(1) for x in (b.tke, b.rke, b.ippe, b.wppe))
    ke, pe = tke + rke, ippe + wppe
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    t = res.time * 1e3
    for y, label, style in [(ke + pe, "TE", "k-"), (ke, "KE", "C0-"), (pe, "PE", "C3-"), (tke, "TKE", "C0--"),
                            (rke, "RKE", "C2:"), (ippe, "IPPE", "C3--"), (wppe, "WPPE", "C1:")]:
        ax.plot(t, y, style, label=label, lw=1.2)
    ax.set_xlabel("time (ms)")
    ax.set_ylabel("energy (J)")
    ax.set_title(f"{res.kind} pulse, $P_c$ = {res.confining_pressure:g} Pa, A = {res.amplitude * 1e3:g} mm")
    ax.legend(ncol=2, fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path


def plot_envelopes(results, path: Path) -> Path:
    """Paper Fig. 6: per bin, the largest |v_x|, |v_y|, |v_z| over the run,
    normalised by the largest of all; one panel per result (P, S side by side)."""
    fig, axes = plt.subplots(1, len(results), figsize=(5 * len(results), 4), sharey=True, squeeze=False)
    for ax, res in zip(axes[0], results):
        envelope = res.bins.vmax.max(0)                    # (n_bins, 3)
        envelope = envelope / envelope.max()
        number = range(1, res.n_bins + 1)
        for k, (axis, colour) in enumerate(zip("xyz", ("C0", "C3", "C2"))):
            ax.plot(number, envelope[:, k], "o-", color=colour, ms=3, label=f"$v_{axis}$")
        ax.set_xlabel("bin (1 = wall, %d = piston)" % res.n_bins)
        ax.set_title(f"{res.kind} pulse, $P_c$ = {res.confining_pressure:g} Pa, A = {res.amplitude * 1e3:g} mm")
        ax.legend()
    axes[0, 0].set_ylabel("max |v| / max over bins and axes")
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path
