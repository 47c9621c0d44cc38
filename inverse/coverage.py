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

Several parameters (E and mu) inverted jointly from as many or more
observables (a speed and the rotational share of the KE) do not cancel
their slopes: the first-order step is the weighted least-squares solution
of slopes x step = the difference of the two sets' means, and each
parameter's sigma and degrees of freedom come from the same weights
(:func:`first_order_split`), so the slopes at the truth are needed too.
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
    sigmas, dofs = first_order_split(np.asarray(target_speeds, float)[:, None],
                                     np.asarray(fit_speeds, float)[:, None], [[1.0]])
    return float(sigmas[0]), float(dofs[0])


def first_order_split(targets, fit, slopes) -> tuple[np.ndarray, np.ndarray]:
    """(sigmas (p,), dofs (p,)): to first order, how far from the truth an
    inversion of p parameters on the ``fit`` packings against the ``targets``
    packings' means lands, in its own sigmas, and their Welch-Satterthwaite
    degrees of freedom. ``targets`` (n_t, k) and ``fit`` (n_f, k): k
    observables at the truth, one row per packing (two or more a set);
    ``slopes`` (k, p): d observable / d parameter in the fit's coordinate
    (ln E, ln mu). Each residual is over the standard error of the
    difference of the two means, as :func:`inverse.invert_material` weighs
    it, and the step is the weighted least-squares one; with one observable
    and one parameter the slope cancels (:func:`split_sigmas`)."""
    sets = [np.asarray(v, float) for v in (targets, fit)]
    if any(v.ndim != 2 or len(v) < 2 or not np.all(np.isfinite(v)) for v in sets):
        raise ValueError("each set needs at least two finite speeds (observables: one row per packing)")
    (t, t_error, n_t), (f, f_error, n_f) = (np.array([mean_and_error(col) for col in v.T]).T for v in sets)
    total = t_error**2 + f_error**2
    design = np.asarray(slopes, float) / np.sqrt(total)[:, None]     # (k, p)
    offset = (t - f) / np.sqrt(total)
    precision = np.linalg.pinv(design.T @ design)
    step = precision @ design.T @ offset
    spare = len(offset) - len(step)
    scale = math.sqrt(max(1.0, float(np.sum((offset - design @ step) ** 2)) / spare)) if spare > 0 else 1.0
    sigmas = np.abs(step) / (scale * np.sqrt(np.diag(precision)))
    weights = (precision @ design.T) ** 2                            # (p, k): each residual's share
    shares = np.concatenate([weights * t_error**2 / total, weights * f_error**2 / total], axis=1)
    dofs = np.concatenate([n_t - 1, n_f - 1])
    return sigmas, np.array([satterthwaite_dof(row, dofs) for row in shares])


@dataclasses.dataclass(frozen=True)
class Coverage:
    """Every split of an ensemble into ``n_targets`` targets and ``n_fit`` fit
    members: ``splits`` (tuples of target member indices, fit member indices),
    ``sigmas``, each split's first-order distance from the truth, and
    ``dofs``, the degrees of freedom of its sigma: (n_splits,) for one
    inverted parameter, (n_splits, p) for p (the shares below are then (p,))."""

    splits: tuple
    sigmas: np.ndarray
    dofs: np.ndarray

    def within(self, k: float):
        """The share of splits within ``k`` sigma."""
        return _share(self.sigmas < k)

    def within_interval(self, level: float):
        """The share of splits within their own Student-t interval of
        ``level`` (:func:`t_interval`); ``level`` if calibrated."""
        return _share(self.sigmas < t_interval(level, self.dofs))

    def of(self, targets, fit):
        """(sigmas, dof) of one split (member indices)."""
        k = self.splits.index((tuple(targets), tuple(fit)))
        return _number(self.sigmas[k]), _number(self.dofs[k])


def _share(inside) -> float | np.ndarray:
    """The share of splits where ``inside`` (n_splits,) or (n_splits, p) holds."""
    return _number(np.mean(inside, axis=0))


def _number(value) -> float | np.ndarray:
    """A float for one parameter, a (p,) array for several."""
    return float(value) if np.ndim(value) == 0 else np.asarray(value)


def coverage(values, n_targets: int, n_fit: int, slopes=None) -> Coverage:
    """Score every split of the packings' ``values`` at the true material into
    ``n_targets`` target and ``n_fit`` fit members: speeds (n_packings,) for
    one parameter, or (n_packings, k) observables with their ``slopes``
    (k, p), d observable / d parameter (:func:`first_order_split`)."""
    values = np.asarray(values, float)
    if not (n_targets >= 2 and n_fit >= 2 and n_targets + n_fit <= len(values)):
        raise ValueError(f"n_targets and n_fit must each be >= 2 and together <= {len(values)} (the packings), "
                         f"got {n_targets} and {n_fit}")
    one = values.ndim == 1
    if one:
        values, slopes = values[:, None], [[1.0]]
    elif slopes is None:
        raise ValueError("observables (n_packings, k) need their slopes (k, p): d observable / d parameter")
    splits, scores = [], []
    for targets in itertools.combinations(range(len(values)), n_targets):
        rest = [k for k in range(len(values)) if k not in targets]
        for fit in itertools.combinations(rest, n_fit):
            splits.append((targets, fit))
            scores.append(first_order_split(values[list(targets)], values[list(fit)], slopes))
    sigmas, dofs = (np.array([score[i] for score in scores]) for i in (0, 1))
    return Coverage(tuple(splits), sigmas[:, 0] if one else sigmas, dofs[:, 0] if one else dofs)
