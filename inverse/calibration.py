"""How often an inversion on independent packings lands within its reported
uncertainty, from speeds measured at the true material.

An inversion of a material parameter on the packings ``fit`` against target
speeds from the packings ``targets`` ends where the fitted mean speed meets
the target mean (a zero residual), and reports as 1 sigma the standard error
of the difference of the two means carried through d v / d parameter. To
first order the distance of the recovered value from the truth, in its own
sigmas, is then the distance of the two sets' mean speeds *at the truth*, in
standard errors of their difference: the derivative cancels. So every split
of an ensemble into targets and fit can be scored from one forward speed per
packing, and the share of splits within 1 and 2 sigma says whether the
reported uncertainty is calibrated (about 68 % and 95 % if it is).
"""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np

from jaxwave.ensemble import mean_and_error


def split_sigmas(target_speeds, fit_speeds) -> float:
    """|mean(targets) - mean(fit)| over the standard error of the difference
    (each set's sample standard deviation over sqrt(n)); both sets need two
    or more finite speeds (m/s, any consistent unit)."""
    sets = [np.asarray(v, float) for v in (target_speeds, fit_speeds)]
    if any(len(v) < 2 or not np.all(np.isfinite(v)) for v in sets):
        raise ValueError("each set needs at least two finite speeds")
    (t, t_error, _), (f, f_error, _) = (mean_and_error(v) for v in sets)
    return abs(t - f) / math.hypot(t_error, f_error)


@dataclasses.dataclass(frozen=True)
class Coverage:
    """Every split of an ensemble into ``n_targets`` targets and ``n_fit`` fit
    members: ``splits`` (tuples of target member indices, fit member indices)
    and ``sigmas``, each split's first-order distance from the truth."""

    splits: tuple
    sigmas: np.ndarray

    def within(self, k: float) -> float:
        """The share of splits within ``k`` sigma."""
        return float(np.mean(self.sigmas < k))

    def of(self, targets, fit) -> float:
        """The sigmas of one split (member indices)."""
        return float(self.sigmas[self.splits.index((tuple(targets), tuple(fit)))])


def coverage(speeds, n_targets: int, n_fit: int) -> Coverage:
    """Score every split of the packings' ``speeds`` (one per packing, at the
    true material) into ``n_targets`` target and ``n_fit`` fit members."""
    speeds = np.asarray(speeds, float)
    if not (n_targets >= 2 and n_fit >= 2 and n_targets + n_fit <= len(speeds)):
        raise ValueError(f"n_targets and n_fit must each be >= 2 and together <= {len(speeds)} (the packings), "
                         f"got {n_targets} and {n_fit}")
    splits, sigmas = [], []
    for targets in itertools.combinations(range(len(speeds)), n_targets):
        rest = [k for k in range(len(speeds)) if k not in targets]
        for fit in itertools.combinations(rest, n_fit):
            splits.append((targets, fit))
            sigmas.append(split_sigmas(speeds[list(targets)], speeds[list(fit)]))
    return Coverage(tuple(splits), np.asarray(sigmas))
