"""The compiled contact kernel (jaxwave.engine.native) against the XLA kernel
it stands in for: the same contacts, the same derivatives, under vmap, and
the choice between them."""

import dataclasses
import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxwave as jw
from jaxwave.engine import native
from jaxwave.engine.build import EngineSpec, allocate_body_rows, allocate_neighbors, make_engine
from jaxwave.engine.forces import ContactInputs, KernelShape, contact_forces
from jaxwave.engine.layout import masses, member_inverse_mass
from jaxwave.pulse_drive import pulse_scene
from conftest import top_of_seed

pytestmark = pytest.mark.skipif(not native.available(), reason="the compiled kernel is not built on this machine")

DAMPING = {None: 0.0, "viscoelastic": 3e6, "tsuji": 0.8, "coeff_restitution": 0.8}


def _material(column, friction, damping, dtype=jnp.float64):
    m = column.material
    dashpot = dict(damping=damping, damping_coefficient=DAMPING[damping]) if damping else {}
    return jw.Material(m.youngs_modulus, m.poisson_ratio, m.density, friction=friction, **dashpot).astype(dtype)


@pytest.fixture(scope="module")
def top():
    return top_of_seed(0.1)


def _inputs(top, material, history_scale, precision="f64", seed=0):
    """A P-pulse scene on the top of a seed column (grains, floor, piston
    members), its kernel shape and contact inputs with random velocities,
    spins and histories of ``history_scale`` m."""
    scene = pulse_scene(top, "P", 1e-3)
    engine = make_engine(scene, material, EngineSpec(1e-6, precision=precision))
    p = engine.particles(scene)
    x = p.reference
    rows = allocate_neighbors(engine, x, p.radius)
    body_rows = allocate_body_rows(engine, x)
    terms, dtype = engine.layout.terms, engine.dtype
    rng = np.random.default_rng(seed)
    n, n_particles = terms.n_grains, x.shape[0]

    def noise(shape, scale):
        return jnp.asarray(rng.normal(0.0, scale, shape), dtype)

    f = terms.frictional
    inputs = ContactInputs(x, noise((n_particles, 3), 1e-2), noise((n_particles, 3), 30.0) if f else None,
                           _opposite_copies(rows.idx, rng.normal(0.0, history_scale, rows.idx.shape + (3,)), dtype)
                           if f else None,
                           noise((n, 3), history_scale) if f else None,
                           noise(body_rows.idx.shape + (3,), history_scale) if f else None, rows,
                           body_rows.idx)
    m = masses(engine.layout, material, p)
    return KernelShape(terms, 1e-6, engine.layout.lateral_width), inputs, p.radius, m, \
        member_inverse_mass(engine.layout, m)


def _opposite_copies(idx, history, dtype):
    """``history`` with each pair's second copy set to minus its first, as a run keeps them."""
    idx, n = np.asarray(idx), idx.shape[0]
    for i in range(n):
        for k, j in enumerate(idx[i]):
            if i < j < n:
                history[j, list(idx[j]).index(i)] = -history[i, k]
    return jnp.asarray(history, dtype)


def _assert_contacts_close(native_contacts, xla_contacts, rtol):
    assert native_contacts._fields == xla_contacts._fields
    for field, a, b in zip(xla_contacts._fields, native_contacts, xla_contacts):
        assert (a is None) == (b is None), field
        if a is None:
            continue
        assert a.shape == b.shape and a.dtype == b.dtype, field
        scale = float(jnp.abs(b).max())
        assert float(jnp.abs(a - b).max()) <= rtol * scale, field


@pytest.mark.parametrize("friction,damping", [(0.0, None), (0.0, "viscoelastic"), (0.5, None),
                                              (0.5, "viscoelastic"), (0.3, "tsuji"), (0.3, "coeff_restitution")])
@pytest.mark.parametrize("history_scale", [1e-9, 1e-6])   # mostly sticking; mostly sliding
def test_every_output_matches_the_xla_kernel(top, friction, damping, history_scale):
    material = _material(top, friction, damping)
    kernel, inputs, radius, mass, member_inv = _inputs(top, material, history_scale)
    for with_energy in (False, True):
        xla = contact_forces(material, kernel, inputs, radius, mass, member_inv, with_energy)
        compiled = native.compiled_contacts(material, kernel, inputs, radius, mass, member_inv,
                                                             with_energy)
        _assert_contacts_close(type(xla)(*compiled), xla, rtol=1e-12)
    assert float(jnp.abs(xla.force).max()) > 0


@pytest.mark.slow   # float32 is an opt-in: its own compiled programs
def test_float32_matches_the_xla_kernel(top):
    material = _material(top, 0.5, "viscoelastic", jnp.float32)
    kernel, inputs, radius, mass, member_inv = _inputs(top, material, 1e-7, precision="f32")
    xla = contact_forces(material, kernel, inputs, radius, mass, member_inv, True)
    compiled = native.compiled_contacts(material, kernel, inputs, radius, mass, member_inv, True)
    assert xla.force.dtype == jnp.float32
    _assert_contacts_close(type(xla)(*compiled), xla, rtol=2e-5)


def test_the_two_history_copies_of_a_pair_are_exact_opposites(top):
    material = _material(top, 0.5, "viscoelastic")
    kernel, inputs, radius, mass, member_inv = _inputs(top, material, 1e-7)
    idx = np.asarray(inputs.grain_rows.idx)
    n = idx.shape[0]
    out = native.compiled_contacts(material, kernel, inputs, radius, mass, member_inv, False)
    history = np.asarray(out[2])
    pairs = [(i, k, j, list(idx[j]).index(i)) for i in range(n) for k, j in enumerate(idx[i]) if i < j < n]
    mine = np.array([history[i, k] for i, k, _, _ in pairs])
    theirs = np.array([history[j, l] for _, _, j, l in pairs])
    assert np.sum(np.linalg.norm(mine, axis=1) > 0) > n / 2
    np.testing.assert_array_equal(mine, -theirs)


def test_differentiated_values_are_the_compiled_kernels(top):
    """Under jvp and grad the values are the compiled call's, bit for bit
    (the derivatives come beside them, tested below)."""
    material = _material(top, 0.5, "viscoelastic")
    kernel, inputs, radius, mass, member_inv = _inputs(top, material, 1e-7)

    def force_of(log_e, position):
        mat = dataclasses.replace(material, youngs_modulus=material.youngs_modulus * jnp.exp(log_e))
        return tuple(native.compiled_contacts(mat, kernel, inputs._replace(position=position), radius, mass,
                                              member_inv, False))[0]

    x = inputs.position
    tangent = jnp.asarray(np.random.default_rng(1).normal(0.0, 1e-7, x.shape))

    @jax.jit
    def values(tangent):
        primal, _ = jax.jvp(force_of, (0.0, x), (1.0, tangent))
        value, _ = jax.value_and_grad(lambda p: jnp.sum(force_of(0.0, p) ** 2))(x)
        return primal, value, force_of(0.0, x)

    primal, value, plain = values(tangent)
    np.testing.assert_array_equal(primal, plain)
    assert float(value) == float(jnp.sum(plain ** 2))


def test_a_vmapped_call_is_the_calls_one_by_one(top):
    material = _material(top, 0.5, "viscoelastic")
    kernel, inputs, radius, mass, member_inv = _inputs(top, material, 1e-7)
    compiled = native.compiled_contacts
    shifts = jnp.asarray([0.0, 2e-7])

    def force(shift):
        moved = inputs._replace(position=inputs.position + shift)
        return tuple(compiled(material, kernel, moved, radius, mass, member_inv, False))[0]

    batched = jax.vmap(force)(shifts)
    for b, shift in enumerate(shifts):
        np.testing.assert_array_equal(batched[b], force(shift))


def test_the_history_written_over_its_input_leaves_the_callers_array_alone(top):
    """The call writes the new grain history into the old one's buffer: an
    input the caller still holds keeps its values, eager, jitted and
    vmapped over histories, and the new history is the XLA kernel's."""
    material = _material(top, 0.5, "viscoelastic")
    kernel, inputs, radius, mass, member_inv = _inputs(top, material, 1e-7)
    compiled = native.compiled_contacts
    kept = np.asarray(inputs.history).copy()

    def new_history(history):
        return tuple(compiled(material, kernel, inputs._replace(history=history), radius, mass, member_inv,
                              False))[2]

    expected = np.asarray(tuple(contact_forces(material, kernel, inputs, radius, mass, member_inv, False))[2])
    for call in (new_history, jax.jit(new_history)):
        np.testing.assert_allclose(call(inputs.history), expected, rtol=0, atol=1e-12 * np.abs(expected).max())
        np.testing.assert_array_equal(np.asarray(inputs.history), kept)
    histories = jnp.stack([inputs.history, -inputs.history])
    batched = jax.vmap(new_history)(histories)
    np.testing.assert_array_equal(batched[0], new_history(inputs.history))
    np.testing.assert_array_equal(batched[1], new_history(-inputs.history))
    np.testing.assert_array_equal(np.asarray(histories[0]), kept)


def test_the_kernel_variable_is_checked():
    assert native.requested_kernel({}) == "native"
    assert native.requested_kernel({"JAXWAVE_KERNEL": "XLA"}) == "xla"
    with pytest.raises(ValueError, match="JAXWAVE_KERNEL must be one of"):
        native.requested_kernel({"JAXWAVE_KERNEL": "fortran"})


RUN = """
import json, sys, numpy as np, jaxwave as jw
from jaxwave.engine import native
from conftest import top_of_seed
if sys.argv[1:] == ["choice"]:   # only which kernel the process uses
    print(json.dumps(dict(native=native.available())))
    sys.exit()
column = top_of_seed(0.1)
g = column.group == 0
scene = jw.Scene(column.position[g], column.radius[g], velocity=np.full((int(g.sum()), 3), 1e-3),
                 lateral_width=column.width, wall=True, gravity=9.81)
m = column.material
mat = jw.Material(m.youngs_modulus, m.poisson_ratio, m.density, friction=0.5, damping="viscoelastic",
                  damping_coefficient=3e6)
res = jw.run(scene, mat, 1e-6, 400, record_every=100)
print(json.dumps(dict(native=native.available(), position=np.asarray(res.state.position).tolist())))
"""


def _start(*args, **environ):
    """A new process running RUN with ``args`` under the environment plus ``environ``."""
    return subprocess.Popen([sys.executable, "-c", RUN, *args], env=dict(os.environ, **environ),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=os.path.dirname(__file__))


def _result(process):
    """(the JSON it printed last, its stderr) once ``process`` has ended well."""
    stdout, stderr = process.communicate()
    assert process.returncode == 0, stderr
    return json.loads(stdout.strip().splitlines()[-1]), stderr


@pytest.mark.slow   # three new processes, each compiling a pulse (the build's fallbacks: test_native_build.py)
def test_a_run_on_either_kernel_agrees_and_a_missing_compiler_falls_back(tmp_path):
    """New processes, side by side: a run on the compiled kernel; the same run
    where no compiler works (an empty cache, so nothing built is found),
    which falls back to the XLA kernel with a warning; and the choice of
    JAXWAVE_KERNEL=xla."""
    processes = [_start(), _start(CXX="/bin/false", JAXWAVE_CACHE=str(tmp_path)),
                 _start("choice", JAXWAVE_KERNEL="xla")]
    (compiled, _), (fallback, stderr), (xla, _) = map(_result, processes)
    assert compiled["native"] and not fallback["native"] and not xla["native"]
    assert "using the XLA kernel" in stderr
    a, b = np.asarray(compiled["position"]), np.asarray(fallback["position"])
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
    assert not np.array_equal(a, b)   # two kernels (their sums differ in order), not one twice


def _all_inputs(top, material, history_scale, energy, seed=2):
    """The contact call as a function of every differentiable input, its
    primals and random tangents. The radii grow by 1e-7 of themselves (~2 nm),
    so that no contact overlaps by a mere rounding of its distance (a tangent
    of sqrt(overlap) there is rounding noise in either kernel)."""
    kernel, inputs, radius, mass, member_inv = _inputs(top, material, history_scale)
    radius = radius * (1.0 + 1e-7)
    rng = np.random.default_rng(seed)

    def like(x, scale):
        return None if x is None else jnp.asarray(rng.normal(0.0, scale, jnp.shape(x)), jnp.asarray(x).dtype)

    def f(kernel_fn, mat, position, velocity, omega, history, wall_history, body_history, r, m, m_inv):
        moved = inputs._replace(position=position, velocity=velocity, angular_velocity=omega, history=history,
                                wall_history=wall_history, body_history=body_history)
        return tuple(kernel_fn(mat, kernel, moved, r, m, m_inv, energy))[:-1]   # the strain has no derivative

    primals = (material, inputs.position, inputs.velocity, inputs.angular_velocity, inputs.history,
               inputs.wall_history, inputs.body_history, radius, mass, member_inv)
    scales = (1e-8, 1e-3, 1.0, history_scale, history_scale, history_scale, 1e-6, 1e-4, 1e-3)
    tangents = (jax.tree.map(lambda x: 1e-3 * jnp.asarray(x), material),
                *(like(x, s) for x, s in zip(primals[1:], scales)))
    return f, primals, tangents


def _relative(a, b):
    """||a - b|| / ||b|| over a tuple of arrays (None skipped)."""
    pairs = [(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b))]
    num = sum(float(jnp.sum((x - y) ** 2)) for x, y in pairs)
    return np.sqrt(num / sum(float(jnp.sum(y ** 2)) for _, y in pairs))


SLOW = pytest.mark.slow


@pytest.mark.parametrize("friction,damping,history_scale", [   # histories of 1e-9 m: mostly sticking; 1e-6: sliding
    (0.5, "viscoelastic", 1e-6), pytest.param(0.3, "tsuji", 1e-6, marks=SLOW),
    pytest.param(0.0, None, 1e-9, marks=SLOW), pytest.param(0.5, "viscoelastic", 1e-9, marks=SLOW),
    pytest.param(0.3, "coeff_restitution", 1e-9, marks=SLOW)])
def test_the_tangent_and_adjoint_calls_are_the_xla_kernels_derivatives(top, friction, damping, history_scale):
    """Every output's JVP along random tangents of every input (positions,
    velocities, spins, histories, radii, masses, the material), grains, floor
    and piston members, equals the XLA kernel's to 1e-12; the adjoint passes
    the dot-product test <w, J v> = <J^T w, v> and equals the XLA kernel's
    VJP. The XLA kernel's derivatives are taken op by op: fused by jit they
    round worse (its own eager and jitted JVPs differ by up to ~6e-12)."""
    material = _material(top, friction, damping)
    f, primals, tangents = _all_inputs(top, material, history_scale, energy=True)

    def compiled(*a):
        return f(native.compiled_contacts, *a)

    def xla(*a):
        return f(contact_forces, *a)

    jvp = jax.jit(lambda p, t: jax.jvp(compiled, p, t)[1])(primals, tangents)
    w = jax.tree.map(lambda y: jnp.sin(jnp.arange(y.size, dtype=y.dtype).reshape(y.shape)), jvp)
    vjp = jax.jit(lambda p, w: jax.vjp(compiled, *p)[1](w))(primals, w)
    with jax.disable_jit():
        jvp_xla = jax.jvp(xla, primals, tangents)[1]
        vjp_xla = jax.vjp(xla, *primals)[1](w)
    assert _relative(jvp, jvp_xla) < 1e-12
    assert _relative(vjp, vjp_xla) < 1e-12
    lhs = sum(float(jnp.vdot(a, b)) for a, b in zip(jax.tree.leaves(w), jax.tree.leaves(jvp)))
    rhs = sum(float(jnp.vdot(a, b)) for a, b in zip(jax.tree.leaves(vjp), jax.tree.leaves(tangents)))
    assert abs(lhs - rhs) <= 1e-12 * abs(lhs)
    assert float(jnp.abs(jvp[0]).max()) > 0 and (friction == 0 or float(jnp.abs(vjp[0].friction)) > 0)


def test_tangents_along_a_vmapped_axis_are_the_tangents_one_by_one(top):
    """jax.jacfwd's k directions run as one call (lanes of one pass) and give
    what k separate JVPs give, bit for bit; reverse mode through a vmap (the
    batched transpose) gives each member's own gradient."""
    material = _material(top, 0.5, "viscoelastic")
    f, primals, tangents = _all_inputs(top, material, 1e-7, energy=False)
    x = primals[1]
    directions = jnp.stack([tangents[1], -2.0 * tangents[1], tangents[1] ** 2 / 1e-8])

    def force(position):
        return f(native.compiled_contacts, primals[0], position, *primals[2:])[0]

    @jax.jit
    def both(directions):
        lanes = jax.vmap(lambda t: jax.jvp(force, (x,), (t,))[1])(directions)
        single = [jax.jvp(force, (x,), (t,))[1] for t in directions]
        shifts = jnp.asarray([0.0, 1e-8])
        batched = jax.grad(lambda s: jnp.sum(jax.vmap(lambda d: jnp.sum(force(x + d) ** 2))(s)))(shifts)
        apart = [jax.grad(lambda d: jnp.sum(force(x + d) ** 2))(d) for d in shifts]
        return lanes, single, batched, apart

    lanes, single, batched, apart = both(directions)
    for k in range(3):
        np.testing.assert_array_equal(lanes[k], single[k])
    np.testing.assert_allclose(batched, jnp.stack(apart), rtol=1e-12)


_PULSE_DERIVATIVES = """
import json, sys
import jax, numpy as np
import jaxwave as jw
from jaxwave.column import top_of
from jaxwave.differentiable import wave_speed_fn
from jaxwave.engine import native
from jaxwave.sensitivity import OBSERVABLES, sensitivity
column = top_of(jw.load_column("seed-1000Pa"), 0.3)
m = column.material
material = jw.Material(m.youngs_modulus, m.poisson_ratio, m.density, friction=0.5, damping="viscoelastic",
                       damping_coefficient=3e6)
options = dict(duration=5e-4, n_bins=10)
slopes = sensitivity(column, "P", 1e-3, material=material, arrival="rise", **options)
speed = wave_speed_fn(column, "P", 1e-3, bins="fit", material=material, arrival="rise", **options)
grad = jax.grad(speed)(material)
print(json.dumps(dict(native=native.available(), slopes={k: slopes[k] for k in ("speed_bed", "rotational_share")},
                      grad=[float(grad.youngs_modulus), float(grad.friction), float(grad.density)])))
"""


@pytest.mark.slow
def test_derivatives_through_a_pulse_are_the_pure_jax_kernels():
    """Through a whole 0.5 ms Mindlin pulse (the top 0.3 m of seed-1000Pa),
    the fitted speed's and the rotational share's forward-mode slopes in
    (ln mu, ln E) and the speed's reverse-mode gradient are the pure-JAX
    kernel's (JAXWAVE_KERNEL=xla, another process) to 1e-10."""
    runs = {}
    for kernel in ("native", "xla"):
        env = dict(os.environ, JAXWAVE_KERNEL=kernel)
        out = subprocess.run([sys.executable, "-c", _PULSE_DERIVATIVES], env=env, capture_output=True, text=True,
                             check=True).stdout
        runs[kernel] = json.loads(out.strip().splitlines()[-1])
    assert runs["native"]["native"] and not runs["xla"]["native"]
    for name in ("speed_bed", "rotational_share"):
        value, d_mu, d_e = runs["native"]["slopes"][name]
        assert abs(d_mu) > 0 and abs(d_e) > 0
        np.testing.assert_allclose(runs["native"]["slopes"][name], runs["xla"]["slopes"][name], rtol=1e-10)
    np.testing.assert_allclose(runs["native"]["grad"], runs["xla"]["grad"], rtol=1e-10)
