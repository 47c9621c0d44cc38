"""Figures, written to files with matplotlib (no screen needed).

Each figure is a :class:`matplotlib.figure.Figure` drawn on its own canvas,
without pyplot, so importing jaxwave never changes matplotlib's backend.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.ticker
import numpy as np
from matplotlib.figure import Figure


def _label_log_axis(axis, plain: bool = False):
    """Label a log axis at 1, 2 and 5 per decade (and 1.5, 3, 4, 6, 8 when it
    spans about a decade or less), so a narrow range still has numbers on it;
    ``plain`` writes 150 rather than 1.5 x 10^2."""
    low, high = sorted(axis.get_view_interval())
    decades = np.log10(high / low) if low > 0 else np.inf
    subs = (1.0, 2.0, 5.0) if decades > 1.2 else (1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0, 6.0, 8.0)
    axis.set_major_locator(matplotlib.ticker.LogLocator(base=10.0, subs=subs if decades <= 3 else (1.0,)))
    if plain:
        axis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda v, _: f"{v:g}"))
    else:
        every = matplotlib.ticker.LogFormatterSciNotation(labelOnlyBase=False, minor_thresholds=(np.inf, np.inf))
        axis.set_major_formatter(every)
    axis.set_minor_formatter(matplotlib.ticker.NullFormatter())


def plot_energies(res, path: Path) -> Path:
    """Paper Fig. 3: the bed's energies (sums over the bins) against time."""
    b = res.bins
    tke, rke, ippe, wppe = (x.sum(1) for x in (b.tke, b.rke, b.ippe, b.wppe))
    ke, pe = tke + rke, ippe + wppe
    fig = Figure(figsize=(6.4, 4.2))
    ax = fig.subplots()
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
    return path


def plot_envelopes(results, path: Path) -> Path:
    """Paper Fig. 6: per bin, the largest |v_x|, |v_y|, |v_z| over the run,
    normalised by the largest of all; one panel per result (P, S side by side)."""
    fig = Figure(figsize=(5 * len(results), 4))
    axes = fig.subplots(1, len(results), sharey=True, squeeze=False)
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
    return path


def _error(row, key) -> float:
    """A row's standard error of ``key`` (``<key>_error``, an ensemble's), 0 where it has none."""
    value = row.get(f"{key}_error")
    return float(value) if value is not None and np.isfinite(value) else 0.0


def _series(rows, kind, key):
    """{amplitude: (confining pressures, values, standard errors)} for one kind."""
    out = {}
    for r in rows:
        if r["kind"] == kind:
            out.setdefault(r["amplitude"], []).append((r["confining_pressure"], r[key], _error(r, key)))
    return {a: tuple(np.array(v) for v in zip(*sorted(pts))) for a, pts in sorted(out.items())}


def plot_speed_vs_confining(rows, kind: str, path: Path, key: str = "wave_speed_fit") -> Path:
    """Paper Figs. 4 (P) and 5 (S): wave speed against confining pressure, one
    series per amplitude; error bars where the rows carry ``<key>_error``
    (ensemble tables: the standard error of the mean over packings)."""
    fig = Figure(figsize=(7.6, 4.4))
    ax = fig.subplots()
    for amplitude, (p, v, err) in _series(rows, kind, key).items():
        ax.errorbar(p, v, yerr=err if err.any() else None, fmt="o-", capsize=3, label=f"A = {amplitude * 1e3:g} mm")
    ax.set_xscale("log")
    ax.set_xlabel("confining pressure $P_c$ (Pa)")
    ax.set_ylabel(f"{kind}-wave speed (m/s)")
    ax.set_title(f"{kind} pulses: speed vs confining pressure")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8, loc="center left", bbox_to_anchor=(1.02, 0.5))   # beside the curves, not on them
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    return path


def plot_speed_vs_stable(rows, fits: dict, path: Path, key: str = "wave_speed_fit") -> Path:
    """Paper Fig. 7: log-log wave speed against stable pressure, P and S, with
    the fitted power laws ``fits`` {kind: PowerLawFit}; error bars (both
    axes) where the rows carry ``<key>_error`` and ``stable_pressure_error``."""
    fig = Figure(figsize=(6.4, 4.4))
    ax = fig.subplots()
    markers = {"P": "o", "S": "s"}
    for kind, colour in (("P", "C3"), ("S", "C0")):
        pts = np.array([(r["stable_pressure"], r[key], _error(r, "stable_pressure"), _error(r, key)) for r in rows
                        if r["kind"] == kind and np.isfinite(r["stable_pressure"]) and np.isfinite(r[key])])
        if not len(pts):
            continue
        ax.errorbar(pts[:, 0], pts[:, 1], xerr=pts[:, 2] if pts[:, 2].any() else None,
                    yerr=pts[:, 3] if pts[:, 3].any() else None, fmt=markers[kind], color=colour, mfc="none",
                    capsize=2, label=f"{kind} pulses")
        ax.set_xscale("log")
        ax.set_yscale("log")
        if kind in fits:
            f = fits[kind]
            p = np.geomspace(pts[:, 0].min(), pts[:, 0].max(), 50)
            ax.loglog(p, f.predict(p), "-", color=colour,
                      label=f"{kind}: v = {f.a:.3g} P$^{{{f.b:.3f} \\pm {f.b_err:.3f}}}$")
    if ax.get_legend_handles_labels()[0]:
        _label_log_axis(ax.xaxis)
        _label_log_axis(ax.yaxis, plain=True)
        ax.legend(fontsize=8)
    else:
        ax.text(0.5, 0.5, "no pulse measured", ha="center", va="center", transform=ax.transAxes)
    ax.set_xlabel("stable pressure $P_c + P_{induced}$ (Pa)")
    ax.set_ylabel("wave speed (m/s)")
    ax.set_title("Wave speed vs stable pressure")
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    return path


def plot_compression(rows, trend, prefactor: float, path: Path, free_fit=None, key: str = "wave_speed_fit") -> Path:
    """Paper Fig. 2: the compaction front's speed against confining pressure,
    one colour per piston speed u (circles: the runs ``rows`` of
    :func:`jaxwave.compression.compression_study`), with the Sánchez et al.
    (2022) trend ``trend(P_c, u)`` -> v (m/s) for each u (dashed; its
    prefactor C = ``prefactor`` m/s Pa^(-1/6), fitted). ``free_fit``: a
    PowerLawFit of v against P_c + P_ind, quoted in the legend."""
    fig = Figure(figsize=(9.0, 4.4))
    ax = fig.subplots()
    p_all = np.array([r["confining_pressure"] for r in rows])
    curve = np.geomspace(p_all.min() / 3, p_all.max() * 3, 100)
    for i, u in enumerate(sorted({r["amplitude"] for r in rows})):
        pts = np.array(sorted((r["confining_pressure"], r[key]) for r in rows if r["amplitude"] == u), float)
        ax.plot(pts[:, 0], pts[:, 1], "o", color=f"C{i}", mfc="none", mew=1.5, label=f"u = {u:g} m/s (jaxwave)")
        ax.plot(curve, trend(curve, u), "--", color=f"C{i}", lw=1)
    ax.plot([], [], "k--", lw=1, label=f"Sánchez trend $v = C\\,(P_c + \\rho_b v u)^{{1/6}}$, C = {prefactor:.3g}")
    if free_fit is not None:
        ax.plot([], [], " ", label=f"free fit: $v \\propto (P_c + P_{{ind}})^{{{free_fit.b:.3f} \\pm {free_fit.b_err:.3f}}}$")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.yaxis.set_major_locator(matplotlib.ticker.FixedLocator([100, 150, 200, 300, 400, 600]))
    ax.yaxis.set_major_formatter(matplotlib.ticker.ScalarFormatter())
    ax.yaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    ax.set_xlabel("confining pressure $P_c$ (Pa)")
    ax.set_ylabel("front speed $v_w$ (m/s)")
    ax.set_title("Constant-velocity compression (cf. Sánchez et al. 2022)")
    ax.set_ylim(100, 600)
    ax.legend(fontsize=8, loc="center left", bbox_to_anchor=(1.02, 0.5))
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    return path
