"""Mindlin friction with Coulomb cap: a sphere launched sliding on the wall.

Coulomb friction predicts: while it slides, the contact force is mu m g
against the slip, so v decelerates at mu g and omega spins up at
(5/2) mu g / R; it rolls (v = -omega R) from t* = 2 v0 / (7 mu g) on, at
v = 5/7 v0, and rolling costs no more energy.
"""

import numpy as np
import pytest

import jaxwave as jw

R, G, MU, V0 = 0.01, 9.81, 0.3, 0.5


@pytest.fixture(scope="module")
def launched():
    mat = jw.Material(2.1e10, 0.25, 3200.0, friction=MU)
    m = mat.density * 4 / 3 * np.pi * R**3
    k = (4 / 3) * float(jw.effective_modulus(mat)) * np.sqrt(R)
    delta = (m * G / k) ** (2 / 3)          # static Hertz overlap under the weight
    scene = jw.Scene(np.array([[0.05, R - delta, 0.05]]), np.array([R]),
                     velocity=np.array([[V0, 0.0, 0.0]]), lateral_width=0.1, wall=True, gravity=G)
    t_star = 2 * V0 / (7 * MU * G)
    dt = 2e-6
    n = int(1.5 * t_star / dt) // 100 * 100
    return jw.run(scene, mat, dt, n, record_every=100, trajectory=True), t_star, m


@pytest.mark.slow
def test_sliding_decelerates_at_mu_g_and_spins_up(launched):
    res, t_star, m = launched
    t, v, w = res.time, res.velocity[:, 0, 0], res.angular_velocity[:, 0, 2]
    sliding = (t > 0.1 * t_star) & (t < 0.8 * t_star)
    assert np.polyfit(t[sliding], v[sliding], 1)[0] == pytest.approx(-MU * G, rel=1e-4)
    assert np.polyfit(t[sliding], w[sliding], 1)[0] == pytest.approx(-2.5 * MU * G / R, rel=1e-4)


def test_then_rolls_without_slip_at_five_sevenths(launched):
    res, t_star, m = launched
    t, v, w = res.time, res.velocity[:, 0, 0], res.angular_velocity[:, 0, 2]
    rolling = t > 1.2 * t_star
    np.testing.assert_allclose(v[rolling], 5 / 7 * V0, rtol=2e-3)
    np.testing.assert_allclose(-w[rolling] * R, v[rolling], rtol=2e-3)
    # Energy lost only while sliding: kinetic + rotational is constant once it rolls.
    e = res.kinetic_energy + res.rotational_energy
    assert np.ptp(e[rolling]) / e[rolling].mean() < 1e-3
    assert e[rolling].mean() == pytest.approx(0.5 * m * V0**2 * 5 / 7, rel=2e-3)


@pytest.mark.slow
def test_both_copies_of_a_pair_history_stay_opposite_over_a_long_run():
    """Each grain keeps its own Mindlin history of a contact in its own row
    slot; the two copies must stay equal and opposite through sticking,
    sliding and row rebuilds (a small skin rebuilds the rows often)."""
    from conftest import top_of_seed
    column = top_of_seed(0.15)
    grains = column.group == 0
    rng = np.random.default_rng(7)
    position, n = column.position[grains], int(grains.sum())
    scene = jw.Scene(position, column.radius[grains], velocity=rng.normal(0.0, 1e-3, (n, 3)),
                     angular_velocity=rng.normal(0.0, 0.3, (n, 3)), lateral_width=column.width,
                     wall=True, gravity=9.81)
    mat = jw.Material(2.1e10, 0.25, 3200.0, friction=0.5, damping="viscoelastic", damping_coefficient=3e6)
    res = jw.run(scene, mat, 1e-6, 3000, record_every=100, skin=4e-6)
    memory = res.state.contacts
    idx, history = np.asarray(memory.grains.idx), np.asarray(memory.history)
    moved = np.asarray(memory.grains.neighbors.reference_position) - position   # no groups: user order
    assert np.abs(moved).max() > 1e-6                      # the rows were rebuilt during the run
    pairs = [(i, k, j, list(idx[j]).index(i)) for i in range(n) for k, j in enumerate(idx[i]) if j < n]
    mine = np.array([history[i, k] for i, k, _, _ in pairs])
    theirs = np.array([history[j, l] for _, _, j, l in pairs])
    assert np.sum(np.linalg.norm(mine, axis=1) > 0) > n    # most grains hold some history
    np.testing.assert_allclose(mine, -theirs, rtol=0, atol=4 * np.finfo(float).eps * np.abs(mine).max())
