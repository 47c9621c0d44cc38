"""inverse.coverage: the first-order sigmas of inversions on independent packings."""

import math

import numpy as np
import pytest

from inverse import coverage, split_sigmas
from inverse.coverage import first_order_split, t_interval
from jaxwave.ensemble import satterthwaite_dof


def test_split_sigmas_by_hand():
    # targets 1, 3: mean 2, sd sqrt(2), se 1; fit 4, 6: mean 5, se 1 -> 3 / sqrt(2),
    # at (1 + 1)^2 / (1/1 + 1/1) = 2 degrees of freedom
    sigmas, dof = split_sigmas([1.0, 3.0], [4.0, 6.0])
    assert sigmas == pytest.approx(3 / math.sqrt(2), rel=1e-12)
    assert dof == pytest.approx(2.0, rel=1e-12)


def test_satterthwaite_dof_closed_forms():
    assert satterthwaite_dof([0.3, 0.3], [3, 3]) == pytest.approx(6.0)     # equal parts: the sum of the dofs
    assert satterthwaite_dof([0.3, 0.0], [3, 1]) == pytest.approx(3.0)     # a zero part adds nothing
    assert satterthwaite_dof([0.3, 0.1], [3, math.inf]) == pytest.approx(0.16 / (0.09 / 3))
    assert satterthwaite_dof([0.3, 0.1], [math.inf, math.inf]) == math.inf
    with pytest.raises(ValueError, match="dofs > 0"):
        satterthwaite_dof([0.3], [0])


def test_t_interval_is_the_student_table():
    assert t_interval(0.95, 4) == pytest.approx(2.776, abs=5e-4)           # the printed t table
    assert t_interval(0.95, 1) == pytest.approx(12.706, abs=5e-4)
    assert t_interval(0.95, math.inf) == pytest.approx(1.960, abs=5e-4)
    with pytest.raises(ValueError, match="level must be in"):
        t_interval(95, 4)


def test_split_sigmas_of_large_normal_sets_are_standard_normal():
    rng = np.random.default_rng(0)
    z = np.array([split_sigmas(rng.normal(300, 9, 50), rng.normal(300, 9, 50))[0] for _ in range(4000)])
    assert np.mean(z < 1) == pytest.approx(math.erf(1 / math.sqrt(2)), abs=0.03)    # 0.683
    assert np.mean(z < 2) == pytest.approx(math.erf(2 / math.sqrt(2)), abs=0.015)   # 0.954


def test_small_sets_need_the_t_interval():
    # 4 + 3 packings: +- 2 sigma holds about 90 % of draws, the 95 % Welch t interval 95-96 %
    rng = np.random.default_rng(1)
    z, dof = np.array([split_sigmas(rng.normal(300, 9, 4), rng.normal(300, 9, 3)) for _ in range(20000)]).T
    assert np.mean(z < 2) < 0.92
    assert np.mean(z < t_interval(0.95, dof)) == pytest.approx(0.955, abs=0.01)
    assert np.mean(z < t_interval(0.683, dof)) == pytest.approx(0.69, abs=0.02)


def test_coverage_scores_every_split_once():
    speeds = [451.7, 423.0, 418.7, 395.8, 387.0, 400.3, 390.5]
    result = coverage(speeds, 4, 3)
    assert len(result.splits) == math.comb(7, 4)
    assert len(set(result.splits)) == len(result.splits)
    assert result.of((0, 1, 2, 3), (4, 5, 6)) == pytest.approx(split_sigmas(speeds[:4], speeds[4:]))
    assert result.within(1e9) == 1.0 and result.within(0.0) == 0.0
    assert result.within_interval(0.999999) == 1.0 and result.within_interval(1e-9) == 0.0
    assert len(coverage(speeds, 2, 2).splits) == math.comb(7, 2) * math.comb(5, 2)


@pytest.mark.parametrize("n_targets, n_fit", [(1, 3), (4, 4), (3, 1)])
def test_coverage_rejects_impossible_splits(n_targets, n_fit):
    with pytest.raises(ValueError, match="n_targets and n_fit"):
        coverage(np.arange(7.0), n_targets, n_fit)


def test_split_sigmas_needs_two_finite_speeds_a_set():
    with pytest.raises(ValueError, match="two finite"):
        split_sigmas([1.0], [2.0, 3.0])
    with pytest.raises(ValueError, match="two finite"):
        split_sigmas([1.0, np.nan], [2.0, 3.0])


def test_one_observable_and_one_parameter_reduce_to_the_speed_split():
    rng = np.random.default_rng(2)
    speeds = rng.normal(400, 20, 7)
    for slope in (0.3, -250.0):            # the slope cancels
        joint = coverage(speeds[:, None], 4, 3, slopes=[[slope]])
        assert np.allclose(joint.sigmas[:, 0], coverage(speeds, 4, 3).sigmas, rtol=1e-12)
        assert np.allclose(joint.dofs[:, 0], coverage(speeds, 4, 3).dofs, rtol=1e-12)


def test_a_joint_split_by_hand():
    # slopes diag(2, 4): each parameter steps by its own observable's offset over its slope,
    # so its sigma is that observable's offset over the standard error of the difference
    targets = np.array([[1.0, 10.0], [3.0, 14.0]])        # means 2, 12; se 1, 2
    fit = np.array([[4.0, 9.0], [6.0, 11.0]])             # means 5, 10; se 1, 1
    sigmas, dofs = coverage(np.vstack([targets, fit]), 2, 2, slopes=[[2.0, 0.0], [0.0, 4.0]]).of((0, 1), (2, 3))
    assert sigmas == pytest.approx([3 / math.sqrt(2), 2 / math.sqrt(5)], rel=1e-12)
    assert dofs == pytest.approx([2.0, satterthwaite_dof([4.0, 1.0], [1, 1])], rel=1e-12)


def test_joint_t_intervals_hold_their_level_on_normal_draws():
    # two parameters from two mixed observables (a speed-like and a share-like one),
    # 4 + 4 packings: each parameter's 95 % Welch t interval holds about 95 % of draws
    rng = np.random.default_rng(3)
    slopes = np.array([[40.0, 300.0], [0.08, 0.01]])      # d (v, share) / d (ln mu, ln E)
    draws = [np.column_stack([rng.normal(490, 25, 8), rng.normal(0.145, 0.01, 8)]) for _ in range(8000)]
    scores = [first_order_split(v[:4], v[4:], slopes) for v in draws]
    sigmas, dofs = (np.array([s[i] for s in scores]) for i in (0, 1))
    inside = sigmas < t_interval(0.95, dofs)
    assert np.mean(inside, axis=0) == pytest.approx([0.95, 0.95], abs=0.012)
    assert np.all(np.mean(sigmas < 2, axis=0) < 0.94)    # +- 2 sigma is too narrow at these dofs


def test_observables_need_their_slopes():
    with pytest.raises(ValueError, match="need their slopes"):
        coverage(np.ones((7, 2)), 2, 2)
