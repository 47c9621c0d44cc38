"""inverse.calibration: the first-order sigmas of inversions on independent packings."""

import math

import numpy as np
import pytest

from inverse import coverage, split_sigmas


def test_split_sigmas_by_hand():
    # targets 1, 3: mean 2, sd sqrt(2), se 1; fit 4, 6: mean 5, se 1 -> 3 / sqrt(2)
    assert split_sigmas([1.0, 3.0], [4.0, 6.0]) == pytest.approx(3 / math.sqrt(2), rel=1e-12)


def test_split_sigmas_of_large_normal_sets_are_standard_normal():
    rng = np.random.default_rng(0)
    z = np.array([split_sigmas(rng.normal(300, 9, 50), rng.normal(300, 9, 50)) for _ in range(4000)])
    assert np.mean(z < 1) == pytest.approx(math.erf(1 / math.sqrt(2)), abs=0.03)    # 0.683
    assert np.mean(z < 2) == pytest.approx(math.erf(2 / math.sqrt(2)), abs=0.015)   # 0.954


def test_coverage_scores_every_split_once():
    speeds = [451.7, 423.0, 418.7, 395.8, 387.0, 400.3, 390.5]
    result = coverage(speeds, 4, 3)
    assert len(result.splits) == math.comb(7, 4)
    assert len(set(result.splits)) == len(result.splits)
    assert result.of((0, 1, 2, 3), (4, 5, 6)) == pytest.approx(split_sigmas(speeds[:4], speeds[4:]))
    assert result.within(1e9) == 1.0 and result.within(0.0) == 0.0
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
