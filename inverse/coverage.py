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
packing, and the share of splits within an interval says whether the
reported uncertainty is calibrated.

Each standard error rests on n - 1 degrees of freedom, so with a few
packings a side the distance follows Student's t with the Welch-Satterthwaite
degrees of freedom, not the normal law: a level-q interval is
+- t_q(dof) sigma (:func:`t_interval`), wider than the normal +- z_q.
"""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
from scipy import stats

from jaxwave.ensemble import mean_and_error, satterthwaite_dof


def t_interval(level: float, dof) -> np.ndarray:
    """The half-width, in sigmas, of the two-sided Student-t interval holding
    ``level`` (0 < level < 1) of draws at ``dof`` degrees of freedom (inf:
    the normal law; 0.683 and 0.954 give 1 and 2)."""
    if not 0 < level < 1:
        raise ValueError(f"level must be in (0, 1), got {level}")
    return stats.t.ppf((1 + level) / 2, dof)


def split_sigmas(target_speeds, fit_speeds) -> tuple[float, float]:
    """(|mean(targets) - mean(fit)| over the standard error of the
    difference, its Welch-Satterthwaite degrees of freedom); each set's
    standard error is its sample standard deviation over sqrt(n), and both
    sets need two or more finite speeds (m/s, any consistent unit)."""
    sets = [np.asarray(v, float) for v in (target_speeds, fit_speeds)]
    if any(len(v) < 2 or not np.all(np.isfinite(v)) for v in sets):
        raise ValueError("each set needs at least two finite speeds")
    (t, t_error, n_t), (f, f_error, n_f) = (mean_and_error(v) for v in sets)
    dof = satterthwaite_dof([t_error**2, f_error**2], [n_t - 1, n_f - 1])
    return abs(t - f) / math.hypot(t_error, f_error), dof


@dataclasses.dataclass(frozen=True)
class Coverage:
    """Every split of an ensemble into ``n_targets`` targets and ``n_fit`` fit
    members: ``splits`` (tuples of target member indices, fit member indices),
    ``sigmas``, each split's first-order distance from the truth, and
    ``dofs``, the degrees of freedom of its sigma."""

    splits: tuple
    sigmas: np.ndarray
    dofs: np.ndarray

    def within(self, k: float) -> float:
        """The share of splits within ``k`` sigma."""
        return float(np.mean(self.sigmas < k))

    def within_interval(self, level: float) -> float:
        """The share of splits within their own Student-t interval of
        ``level`` (:func:`t_interval`); ``level`` if calibrated."""
        return float(np.mean(self.sigmas < t_interval(level, self.dofs)))

    def of(self, targets, fit) -> tuple[float, float]:
        """(sigmas, dof) of one split (member indices)."""
        k = self.splits.index((tuple(targets), tuple(fit)))
        return float(self.sigmas[k]), float(self.dofs[k])


def coverage(speeds, n_targets: int, n_fit: int) -> Coverage:
    """Score every split of the packings' ``speeds`` (one per packing, at the
    true material) into ``n_targets`` target and ``n_fit`` fit members."""
    speeds = np.asarray(speeds, float)
    if not (n_targets >= 2 and n_fit >= 2 and n_targets + n_fit <= len(speeds)):
        raise ValueError(f"n_targets and n_fit must each be >= 2 and together <= {len(speeds)} (the packings), "
                         f"got {n_targets} and {n_fit}")
    splits, scores = [], []
    for targets in itertools.combinations(range(len(speeds)), n_targets):
        rest = [k for k in range(len(speeds)) if k not in targets]
        for fit in itertools.combinations(rest, n_fit):
            splits.append((targets, fit))
            scores.append(split_sigmas(speeds[list(targets)], speeds[list(fit)]))
    sigmas, dofs = np.asarray(scores).T
    return Coverage(tuple(splits), sigmas, dofs)
