"""FIRE, the fast inertial relaxation engine (Bitzek et al., PRL 97, 170201 (2006)).

A dynamics on a force F(x) (not necessarily the gradient of anything: the
nudged elastic band's is not): velocity Verlet-like steps ``v += dt F;
x += dt v``, with the velocity mixed towards F while the power F.v is
positive, dt grown by ``FIRE_F_INC`` (up to dt_max) after ``FIRE_N_MIN`` such
steps, and v zeroed, dt multiplied by ``FIRE_F_DEC`` when F.v < 0. No
coordinate moves more than ``max_move`` in a step. The caller owns the loop
(it computes F, decides convergence and which steps to refuse):
:func:`fire_step` proposes the next point, :func:`fire_refuse` resets the
state after a refused one. Pure JAX (inside jit and while loops).
"""

from __future__ import annotations

import jax.numpy as jnp

#: FIRE's constants, the values Bitzek et al. recommend: steps of positive
#: power before dt grows, dt growth and cut factors, initial mixing, its decay.
FIRE_N_MIN, FIRE_F_INC, FIRE_F_DEC, FIRE_ALPHA0, FIRE_F_ALPHA = 5, 1.1, 0.5, 0.1, 0.99


def fire_step(x, v, force, dt, alpha, npos, dt_max, max_move):
    """One FIRE step from x (any shape) with velocity v and force F (both of
    x's shape); dt, alpha (scalars) and npos (int, consecutive steps of
    positive power) are FIRE's state, dt_max the largest time step and
    max_move the largest change of any coordinate (length units of x).

    Returns ``(x_new, v, dt, alpha, npos)``: the proposed point and the state
    after moving there (pass it to :func:`fire_refuse` if x_new is refused).
    """
    power = jnp.sum(force * v)
    fnorm = jnp.sqrt(jnp.sum(force * force))
    vnorm = jnp.sqrt(jnp.sum(v * v))
    up = power > 0
    v = jnp.where(up, (1 - alpha) * v + alpha * vnorm * force / jnp.maximum(fnorm, 1e-300),
                  0.0)
    dt = jnp.where(up, jnp.where(npos >= FIRE_N_MIN, jnp.minimum(dt * FIRE_F_INC, dt_max), dt),
                   dt * FIRE_F_DEC)
    alpha = jnp.where(up & (npos >= FIRE_N_MIN), alpha * FIRE_F_ALPHA,
                      jnp.where(up, alpha, FIRE_ALPHA0))
    npos = jnp.where(up, npos + 1, 0).astype(npos.dtype)
    v = v + dt * force
    dx = dt * v
    big = jnp.max(jnp.abs(dx))
    dx = dx * jnp.minimum(1.0, max_move / jnp.maximum(big, 1e-300))
    return x + dx, v, dt, alpha, npos


def fire_refuse(ok, v, dt, alpha, npos):
    """The state after a step that was taken (``ok`` true: unchanged) or
    refused (``ok`` false: v zeroed, dt cut, mixing and npos reset). Returns
    ``(v, dt, alpha, npos)``."""
    return (jnp.where(ok, v, 0.0), jnp.where(ok, dt, dt * FIRE_F_DEC),
            jnp.where(ok, alpha, FIRE_ALPHA0), jnp.where(ok, npos, 0))
