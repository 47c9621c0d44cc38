"""The inversion's minimisers, over the unconstrained coordinates z.

:func:`levenberg_marquardt` (the default) works on the residuals: each
evaluation is one forward-mode pass through the simulator that gives the
residuals r and their Jacobian J together (:func:`jaxwave.slopes.jacobian_fn`),
and a step solves (JᵀJ + λ diag JᵀJ) δz = -Jᵀr, kept where it lowers the
loss mean(r²), else retried with λ ten times larger; after four retries
in a row the point is taken as stationary. A least-squares fit of one or
two parameters takes a handful of evaluations. Where the residuals move
in small steps (contacts that start or stop slipping), central
differences over a finite step give J the trend's slope instead.
:func:`optax_steps` runs any optax transformation on the loss instead.

Both return ``(z, history, converged, evaluations)``: one history entry a
step (its loss, gradient norm and the parameters, from ``report(z)``);
``check(z, step)`` refuses the point a step would reach.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxwave.slopes import METHODS, jacobian, jacobian_fn

REJECTIONS = 4   # steps in a row that do not lower the loss (lambda x 1e4): stationary at the residuals' resolution


def _entry(k: int, value: float, gradient, report, z, progress: bool) -> dict:
    entry = {"step": k, "loss": float(value), "gradient_norm": float(np.linalg.norm(np.asarray(gradient))),
             **report(z)}
    if progress:
        print("  step {step:3d}  loss {loss:.3e}  |grad| {gradient_norm:.2e}  ".format(**entry)
              + "  ".join(f"{n} = {v:.6g}" for n, v in entry.items()
                          if n not in ("step", "loss", "gradient_norm")), flush=True)
    if not np.isfinite(value):
        raise FloatingPointError(
            f"the loss is {float(value)} at step {k} ({entry}): a pulse did not reach the measured bins "
            "within the duration (lengthen it, or measure nearer the piston), or a run failed "
            "(neighbour rows overflowed or a grain escaped: start nearer the answer)")
    return entry


def levenberg_marquardt(residuals, z, steps: int, tolerance: float, gradient_tolerance: float, progress: bool,
                        report, check, slopes="forward"):
    """Levenberg-Marquardt on ``residuals(z) -> (r, aux)`` (module docstring);
    ``slopes``: J by "forward" (or "reverse") mode, or by central differences with that step
    in z (2p forward runs an evaluation, the trend's slope where the
    residuals move in steps)."""
    if slopes in METHODS:
        at = jacobian_fn(residuals, slopes)
    else:
        compiled = jax.jit(residuals)

        def at(q):
            return jacobian(compiled, q, slopes)

    def evaluate(q):
        jac, (r, _) = at(q)
        return np.asarray(r, np.float64), np.asarray(jac, np.float64)

    r, jac = evaluate(z)
    z, evaluations, damping = np.asarray(z, np.float64), 1, 1e-3
    history, converged = [], False
    for k in range(steps):
        value, gradient = float(np.mean(r**2)), 2.0 * jac.T @ r / len(r)
        history.append(_entry(k, value, gradient, report, z, progress))
        if value < tolerance or history[-1]["gradient_norm"] < gradient_tolerance:
            return z, history, True, evaluations
        normal = jac.T @ jac
        scale = np.diag(np.diag(normal)) + 1e-12 * np.trace(normal) / len(z) * np.eye(len(z))
        for _ in range(REJECTIONS):
            candidate = z + np.linalg.solve(normal + damping * scale, -jac.T @ r)
            check(jnp.asarray(candidate), k)
            r_new, jac_new = evaluate(jnp.asarray(candidate))
            evaluations += 1
            if np.mean(r_new**2) < value:          # NaN (a failed run) is not lower
                z, r, jac, damping = candidate, r_new, jac_new, max(damping / 10, 1e-9)
                break
            damping *= 10
        else:
            converged = True
            break
    return jnp.asarray(z), history, converged, evaluations


def optax_steps(loss, z, optimizer, steps: int, tolerance: float, gradient_tolerance: float, progress: bool,
                report, check):
    """``optimizer`` (an optax GradientTransformation) on ``loss(z)``."""
    opt = optax.with_extra_args_support(optimizer)
    value_and_grad = jax.value_and_grad(loss)

    @jax.jit
    def step(z, state):
        value, grad = value_and_grad(z)
        updates, state = opt.update(grad, state, z, value=value, grad=grad, value_fn=loss)
        return optax.apply_updates(z, updates), state, value, grad

    state = opt.init(z)
    history, evaluations = [], 0
    for k in range(steps):
        new_z, new_state, value, grad = step(z, state)
        evaluations += 1 + int(optax.tree_utils.tree_get(new_state, "num_linesearch_steps", 0))
        history.append(_entry(k, value, grad, report, z, progress))
        if value < tolerance or history[-1]["gradient_norm"] < gradient_tolerance:
            return z, history, True, evaluations
        check(new_z, k)
        z, state = new_z, new_state
    return z, history, False, evaluations
