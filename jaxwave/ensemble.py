"""Ensemble statistics: one pulse on several independent packings.

A wave speed measured on one packing is one sample of the packing-to-packing
scatter. An ensemble result keeps every member's value and reports their mean
and its standard error, s / sqrt(n) with s the sample standard deviation
(ddof = 1) over the members with a finite value (a member whose pulse did not
reach the bins has none). With n < 2 finite values the standard error is NaN.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np

from .tables import row_key

# The per-pulse measurements an ensemble reports as mean +- standard error.
QUANTITIES = ("wave_speed", "wave_speed_fit", "speed_below_top", "bins_below_top", "vy_over_vx", "induced_pressure",
              "induced_pressure_piston", "stable_pressure")


def mean_and_error(values) -> tuple[float, float, int]:
    """(mean, standard error of the mean, n) of the finite entries of ``values``."""
    values = np.asarray([np.nan if v is None else v for v in values], float)
    finite = values[np.isfinite(values)]
    if len(finite) == 0:
        return math.nan, math.nan, 0
    error = float(np.std(finite, ddof=1) / math.sqrt(len(finite))) if len(finite) > 1 else math.nan
    return float(np.mean(finite)), error, len(finite)


def satterthwaite_dof(variances, dofs) -> float:
    """The effective degrees of freedom of a sum of independent variance
    estimates (Welch-Satterthwaite): (sum v)^2 / sum(v^2 / dof), with
    ``variances`` (k,) and their ``dofs`` (k,); an infinite dof is a variance
    known exactly, and with all of them known the result is inf."""
    variances, dofs = np.asarray(variances, float), np.asarray(dofs, float)
    if np.any(variances < 0) or np.any(dofs <= 0):
        raise ValueError("variances must be >= 0 and dofs > 0")
    estimated = np.isfinite(dofs) & (variances > 0)
    spread = float(np.sum(variances[estimated] ** 2 / dofs[estimated]))
    return math.inf if spread == 0 else float(np.sum(variances)) ** 2 / spread


@dataclasses.dataclass(frozen=True, eq=False)
class EnsemblePulse:
    """The same pulse on each member of an ensemble (``members``: one
    :class:`jaxwave.PulseResult` each, member 0 first).

    ``mean(q)`` and ``error(q)`` give the mean and its standard error of a
    quantity of ``QUANTITIES`` (m/s or Pa); ``values(q)`` the members' own.
    """

    members: tuple

    @property
    def kind(self) -> str:
        return self.members[0].kind

    @property
    def amplitude(self) -> float:
        return self.members[0].amplitude

    @property
    def n_members(self) -> int:
        return len(self.members)

    def values(self, quantity: str) -> np.ndarray:
        """(M,) the members' ``quantity`` (a ``QUANTITIES`` name; NaN where a member has none)."""
        if quantity not in QUANTITIES:
            raise ValueError(f"quantity must be one of {', '.join(QUANTITIES)}, got {quantity!r}")
        return np.asarray([np.nan if v is None else v for v in (s.get(quantity) for s in self.member_summaries)],
                          float)

    @functools.cached_property
    def member_summaries(self) -> tuple:
        """Each member's :meth:`jaxwave.PulseResult.summary` (computed once: the results are immutable)."""
        return tuple(member.summary() for member in self.members)

    def mean(self, quantity: str) -> float:
        return mean_and_error(self.values(quantity))[0]

    def error(self, quantity: str) -> float:
        """The standard error of the ensemble mean of ``quantity``."""
        return mean_and_error(self.values(quantity))[1]

    def summary(self) -> dict:
        """JSON record: each quantity's mean, ``<q>_error`` and ``<q>_members``, and each member's summary."""
        out = {"kind": self.kind, "amplitude": self.amplitude, "n_members": self.n_members}
        for quantity in QUANTITIES:
            values = self.values(quantity)
            mean, error, n = mean_and_error(values)
            out.update({quantity: _number(mean), f"{quantity}_error": _number(error), f"{quantity}_n": n,
                        f"{quantity}_members": [_number(v) for v in values]})
        out["members"] = list(self.member_summaries)
        return out


def _number(x):
    return None if x is None or not math.isfinite(x) else float(x)


def ensemble_rows(rows: list[dict], keys) -> list[dict]:
    """Per-member table rows grouped by the values of ``keys`` (e.g. column,
    kind, amplitude and every setting but the member): one row per group with
    those keys, ``n_members``, ``confining_pressure`` and each quantity's
    mean, ``<q>_error`` and ``<q>_n``; groups in first-seen order. Keys
    compare as a table compares them (:func:`jaxwave.tables.row_key`:
    numbers as numbers), so rows read back from a table and rows just
    computed (1.0 and 1, 0.001 and 1e-3) fall in one group."""
    groups: dict = {}
    for row in rows:
        groups.setdefault(row_key(row, keys), []).append(row)
    out = []
    for members in groups.values():
        row = {k: members[0].get(k) for k in keys}
        row.update(confining_pressure=members[0].get("confining_pressure"), n_members=len(members))
        for quantity in QUANTITIES:
            mean, error, n = mean_and_error([m.get(quantity) for m in members])
            row.update({quantity: mean, f"{quantity}_error": error, f"{quantity}_n": n})
        out.append(row)
    return out
