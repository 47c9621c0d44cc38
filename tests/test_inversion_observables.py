"""inverse.invert_material on observable targets, checked against closed forms.

A hand-built program stands in for the simulator: its bins hold a
rotational share mu / (1 + mu) and its arrivals a front at
v = V0 sqrt(E / E0), so the recovered (E, mu), their standard errors and
their t intervals follow by hand. Its reference pulse is a default P pulse
on a column of Hertz chains (the timestep check of each step reads it).
"""

import dataclasses
import math
import re
import types

import jax.numpy as jnp
import numpy as np
import pytest

import inverse.inversion as inversion
from inverse.inversion import OBSERVABLE_RANGES, Observed, Target, invert_material
from jaxwave.column import chain_column
from jaxwave.engine.runs import check_timestep
from jaxwave.material import Material, hertz_collision_time
from jaxwave.pulse_spec import PulseSpec
from jaxwave.sensitivity import OBSERVABLES
from jaxwave.wavespeed import bin_centres, speed_over

HEIGHT, N_BINS, V0, E0 = 1.0, 8, 100.0, 1e8
T_975_3 = 3.182446305284263      # two-sided 95 % Student-t quantile at 3 degrees of freedom


class ClosedFormProgram:
    """Bins and arrivals with closed-form observables (module docstring)."""

    reference = types.SimpleNamespace(bed_height=HEIGHT, column=chain_column(1000.0, n_layers=10), spec=PulseSpec())

    def bins(self, material, amplitude=None, axis_name=None):
        tke = jnp.ones((4, N_BINS))
        bins = types.SimpleNamespace(tke=tke, rke=material.friction * tke, vmax=jnp.ones((4, N_BINS, 3)),
                                     stress=jnp.ones((4, N_BINS)))
        return bins, jnp.asarray(False)

    def arrivals_of(self, bins, material, amplitude=None):
        speed = V0 * jnp.sqrt(material.youngs_modulus / E0)
        return (HEIGHT - bin_centres(N_BINS, HEIGHT)) / speed

    def speed_of(self, arrivals, bins):
        return speed_over(arrivals, HEIGHT, bins)


@pytest.fixture
def closed_form(monkeypatch):
    monkeypatch.setattr(inversion, "differentiable_pulse", lambda *args, **kw: ClosedFormProgram())


def test_observable_targets_recover_e_and_mu_with_closed_form_errors(closed_form):
    mu, e = 0.3, 2 * E0
    share_err, speed_err = 0.01, 2.0
    observed = {"rotational_share": (mu / (1 + mu), share_err, 4), "speed_bed": (V0 * math.sqrt(2), speed_err, 4)}
    start = Material(E0, 0.25, 2000.0, friction=0.5)
    fitted = invert_material("closed form", [Target("closed form", "P", 1e-3, observables=observed)],
                             params=("E", "mu"), initial=start, steps=40, progress=False)
    assert fitted.values["friction"] == pytest.approx(mu, rel=1e-6)
    assert fitted.values["youngs_modulus"] == pytest.approx(e, rel=1e-6)
    # one residual per observable over its error: d r / d ln mu = mu / (1 + mu)^2 / err, d r / d ln E = v / 2 / err
    free_mu, free_e = share_err * (1 + mu) ** 2 / mu, speed_err / (V0 * math.sqrt(2) / 2)
    assert fitted.free_std["friction"] == pytest.approx(free_mu, rel=1e-6)
    assert fitted.free_std["youngs_modulus"] == pytest.approx(free_e, rel=1e-6)
    assert fitted.std["friction"] == pytest.approx(mu * free_mu, rel=1e-6)
    assert fitted.dof["friction"] == pytest.approx(3.0) and fitted.dof["youngs_modulus"] == pytest.approx(3.0)
    low, high = fitted.interval(0.95)["friction"]
    assert (low, high) == pytest.approx((mu * math.exp(-T_975_3 * free_mu), mu * math.exp(T_975_3 * free_mu)),
                                        rel=1e-6)


def test_observable_residuals_are_relative_or_over_the_error_of_the_difference():
    share = OBSERVABLES.index("rotational_share")
    members = [jnp.zeros(len(OBSERVABLES)).at[share].set(v) for v in (0.10, 0.14)]
    plain = Target("c", "P", 1e-3, observables={"rotational_share": 0.1})
    r, parts = inversion._observable_residuals(members, plain)
    assert float(r[0]) == pytest.approx((0.12 - 0.1) / 0.1)
    assert np.asarray(parts[0]).tolist() == [1.0, math.inf, 0.0, math.inf]
    weighted = Target("c", "P", 1e-3, observables={"rotational_share": Observed(0.1, 0.03, 5)})
    r, parts = inversion._observable_residuals(members, weighted)
    spread = np.var([0.10, 0.14], ddof=1) / 2                 # the simulated mean's variance, 1 dof
    total = 0.03**2 + spread
    assert float(r[0]) == pytest.approx(0.02 / math.sqrt(total))
    assert np.asarray(parts[0]) == pytest.approx([0.03**2 / total, 4.0, spread / total, 1.0])


@pytest.mark.parametrize("observables, message", [
    ({"speed": 1.0}, "must be one of"),
    ({"rotational_share": (0.1, -1.0)}, "error must be a positive number"),
    ({"rotational_share": (0.1, None, 4)}, "needs an error"),
    ({"energy_decay": 0.0}, "is 0: give its error"),
    ([0.1], "must be a dict"),
    ({"rotational_share": -0.1}, r"rotational_share must be in \[0, 1\] \(rotational KE over the total\), got -0.1$"),
    ({"rotational_share": (1.5, 0.1)}, r"rotational_share must be in \[0, 1\] \(rotational KE over the total\), "
                                       r"got 1.5$"),
    ({"speed_bed": -200.0}, r"speed_bed must be > 0 m/s, got -200$"),
    ({"speed_top": (0.0, 5.0)}, r"speed_top must be > 0 m/s, got 0$"),
    ({"vy_over_vx": -0.2}, r"vy_over_vx must be >= 0 \(a ratio of peak speeds\), got -0.2$"),
    ({"induced_pressure": -3.0}, r"induced_pressure must be >= 0 Pa \(a peak rise of the stress\), got -3$"),
    ({"speed_bed": math.inf}, "speed_bed must be a finite number, got inf"),
])
def test_bad_observable_targets_name_the_field(observables, message):
    with pytest.raises(ValueError, match=message):
        Target("c", "P", 1e-3, observables=observables)


def test_every_observable_has_a_physical_range():
    assert set(OBSERVABLE_RANGES) == set(OBSERVABLES)


@pytest.mark.parametrize("target, message", [
    (dict(observables={"rotational_share": -0.1}), "rotational_share must be in"),
    (dict(observables={"rotational_share": 1.5}), "rotational_share must be in"),
    (dict(wave_speed=-100.0), "wave_speed must be a positive number"),
    (dict(wave_speed=math.nan), "wave_speed must be a positive number"),
    (dict(arrival_times=np.array([-1e-4, 1e-4, 2e-4])), r"arrival_times must be >= 0 s .*, got -0.0001 s"),
])
def test_impossible_targets_are_refused_before_any_program_is_built(monkeypatch, target, message):
    monkeypatch.setattr(inversion, "differentiable_pulse", lambda *a, **k: pytest.fail("a program was built"))
    with pytest.raises(ValueError, match=message):
        invert_material("seed-1000Pa", [dict(kind="P", amplitude=1e-3, **target)], params=("mu",),
                        initial=Material(E0, 0.25, 2000.0, friction=0.5), progress=False)


def test_a_step_past_the_stiffness_dt_resolves_is_refused_naming_the_bound(closed_form):
    """A speed of 1e6 m/s asks for E ~ 1e16 Pa; the fit stops where the
    default P pulse's dt = 1 us no longer resolves a collision, as
    jaxwave.pulse would refuse it, and names that E."""
    program, start = ClosedFormProgram(), Material(2.1e10, 0.25, 3200.0)
    spec = program.reference.spec
    impact = 2 * 2 * math.pi * spec.amplitude / spec.period                   # twice the drive's top speed
    t_c = float(hertz_collision_time(start, 2 * 0.01, impact))               # the chains' grains: r = 1 cm
    stiffest = start.youngs_modulus * (t_c / (10 * spec.dt)) ** 2.5           # t_c goes as E^(-2/5)
    with pytest.raises(ValueError) as refused:
        invert_material("chains", [Target("chains", "P", 1e-3, wave_speed=1e6)], initial=start, steps=30,
                        bins=(7, 2), progress=False)
    message = str(refused.value)
    assert re.match(r"the fit's step \d+ took youngs_modulus = \S+ Pa, outside what dt = 1e-06 s resolves", message)
    assert "dt must be <= t_c/10" in message and "Reduce dt" in message          # jaxwave.pulse's own check
    bound = float(re.search(r"youngs_modulus <= (\S+) Pa", message).group(1))
    assert bound == pytest.approx(stiffest, rel=1e-3)
    scene = spec.scene(program.reference.column)
    check_timestep(scene, Material(0.999 * bound, 0.25, 3200.0), spec.dt, impact)
    with pytest.raises(ValueError, match="dt must be <= t_c/10"):
        check_timestep(scene, Material(1.001 * bound, 0.25, 3200.0), spec.dt, impact)


def test_jaxwave_invert_prints_the_refused_step_in_one_line(closed_form, tmp_path, capsys):
    from jaxwave.cli import main as cli
    targets = tmp_path / "targets.csv"
    targets.write_text("column,kind,amplitude,wave_speed\nseed-1000Pa,P,1e-3,1e6\n")
    with pytest.raises(SystemExit) as stop:
        cli(["invert", str(targets), "--bins", "7,2", "--json", str(tmp_path / "fit.json")])
    err = capsys.readouterr().err.strip()
    assert stop.value.code == 2 and len(err.splitlines()) == 1
    assert re.match(r"jaxwave invert: error: the fit's step \d+ took youngs_modulus = ", err)     # no "--steps"
    assert "resolves: E / (2 (1 - nu^2) rho) must stay <= " in err and not (tmp_path / "fit.json").exists()


def test_observables_with_and_without_errors_do_not_mix(closed_form):
    targets = [Target("c", "P", 1e-3, observables={"rotational_share": (0.2, 0.01), "speed_bed": 100.0})]
    with pytest.raises(ValueError, match="or none"):
        invert_material("c", targets, params=("mu",), initial=Material(E0, 0.25, 2000.0, friction=0.5),
                        progress=False)


TOOTH = 0.01     # in ln mu: the teeth of a stepped share


class SteppedShareProgram(ClosedFormProgram):
    """The closed form with a sawtooth in ln(rke / tke) = ln mu + 2 TOOTH frac(ln mu / TOOTH):
    its trend has slope 1 in ln mu, its derivative at any point 3 (steps the derivative misses)."""

    def bins(self, material, amplitude=None, axis_name=None):
        bins, failed = super().bins(material, amplitude, axis_name)
        z = jnp.log(material.friction)
        ratio = jnp.exp(z + 2 * TOOTH * jnp.mod(z / TOOTH, 1.0))
        return types.SimpleNamespace(**{**vars(bins), "rke": ratio * bins.tke}), failed


def test_secant_slopes_follow_the_trend_where_forward_mode_sees_the_steps(monkeypatch):
    monkeypatch.setattr(inversion, "differentiable_pulse", lambda *args, **kw: SteppedShareProgram())
    mu, share_err = 0.3, 0.01
    truth = Material(2 * E0, 0.25, 2000.0, friction=mu)
    bins, _ = SteppedShareProgram().bins(truth)
    share = float(jnp.sum(bins.rke) / jnp.sum(bins.tke + bins.rke))
    observed = {"rotational_share": (share, share_err, 4), "speed_bed": (V0 * math.sqrt(2), 2.0, 4)}
    target = [Target("closed form", "P", 1e-3, observables=observed)]
    at = dict(params=("E", "mu"), initial=truth, steps=0, progress=False)
    forward = invert_material("closed form", target, **at)
    secant = invert_material("closed form", target, slopes=5 * TOOTH, **at)   # five whole teeth each side
    # d share / d ln mu = share (1 - share) d ln(ratio) / d ln mu: 3 pointwise, 1 along the trend
    trend = share_err / (share * (1 - share))
    assert secant.free_std["friction"] == pytest.approx(trend, rel=1e-3)     # central differences: O(h^2)
    assert forward.free_std["friction"] == pytest.approx(trend / 3, rel=1e-6)
    assert secant.free_std["youngs_modulus"] == pytest.approx(forward.free_std["youngs_modulus"], rel=1e-3)


def test_a_fit_stepping_with_secant_slopes_reaches_the_stepped_share(monkeypatch):
    """fit_slopes=h: Levenberg-Marquardt steps along the trend of a share
    that moves in teeth, and lands within a tooth of the truth."""
    monkeypatch.setattr(inversion, "differentiable_pulse", lambda *args, **kw: SteppedShareProgram())
    truth = Material(2 * E0, 0.25, 2000.0, friction=0.3)
    bins, _ = SteppedShareProgram().bins(truth)
    share = float(jnp.sum(bins.rke) / jnp.sum(bins.tke + bins.rke))
    target = [Target("closed form", "P", 1e-3, observables={"rotational_share": share})]
    res = invert_material("closed form", target, params=("mu",), initial=dataclasses.replace(truth, friction=0.5),
                          steps=20, progress=False, fit_slopes=5 * TOOTH)
    assert abs(math.log(float(res.material.friction) / 0.3)) <= TOOTH
    assert res.converged and res.loss_history[-1] < 1e-3 * res.loss_history[0]


@pytest.mark.parametrize("slopes", [0.0, 1.5, "backward", True])
def test_slopes_must_be_forward_or_a_step(closed_form, slopes):
    with pytest.raises(ValueError, match="slopes must be"):
        invert_material("closed form", [Target("closed form", "P", 1e-3, observables={"rotational_share": 0.1})],
                        params=("mu",), initial=Material(E0, 0.25, 2000.0, friction=0.5), slopes=slopes)
