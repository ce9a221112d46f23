"""(Double) DQN targets over valid actions only, importance-weighted Huber loss, adam update.

DQN:  y = r + gamma * (1 - done) * max_{a valid} Q_target(s', a)
DDQN: y = r + gamma * (1 - done) * Q_target(s', argmax_{a valid} Q_online(s', a))
If s' has no valid action (e.g. after an end-effector) the bootstrap term is 0; masking uses
`jnp.where` so no -inf * 0 = NaN can appear. `algo` in {"dqn", "ddqn", "ddqn_per"} selects
(double, prioritized) = (False, False), (True, False), (True, True).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp

if TYPE_CHECKING:
    import optax

__all__ = [
    "ALGOS",
    "algo_flags",
    "masked_argmax",
    "masked_max",
    "td_target",
    "huber",
    "loss_fn",
    "make_optimizer",
    "update_step",
]

ALGOS = ("dqn", "ddqn", "ddqn_per")


def algo_flags(algo: str) -> tuple[bool, bool]:
    """(double, prioritized) for an algorithm name."""
    if algo not in ALGOS:
        raise ValueError(f"algo must be one of {ALGOS}, got {algo!r}")
    return algo != "dqn", algo == "ddqn_per"


def masked_argmax(q: jax.Array, mask: jax.Array) -> jax.Array:
    """argmax over valid actions [..., A] -> [...] int32; 0 if no action is valid."""
    return jnp.argmax(jnp.where(mask, q, -jnp.inf), axis=-1).astype(jnp.int32)


def masked_max(q: jax.Array, mask: jax.Array) -> jax.Array:
    """max over valid actions [..., A] -> [...]; 0 if no action is valid (never -inf)."""
    best = jnp.max(jnp.where(mask, q, -jnp.inf), axis=-1)
    return jnp.where(jnp.any(mask, axis=-1), best, 0.0)


def td_target(
    reward: jax.Array,
    done: jax.Array,
    gamma: jax.Array | float,
    q_next_target: jax.Array,
    q_next_online: jax.Array,
    next_mask: jax.Array,
    double: bool,
) -> jax.Array:
    """TD target y [B] from rewards [B], dones [B], next-state Q-values [B, A] and mask [B, A]."""
    if double:
        a_star = masked_argmax(q_next_online, next_mask)
        boot = jnp.take_along_axis(q_next_target, a_star[..., None], axis=-1)[..., 0]
        boot = jnp.where(jnp.any(next_mask, axis=-1), boot, 0.0)
    else:
        boot = masked_max(q_next_target, next_mask)
    return reward + gamma * jnp.where(done, 0.0, boot)


def huber(x: jax.Array, delta: float = 1.0) -> jax.Array:
    """Elementwise Huber loss: 0.5 x^2 for |x| <= delta, delta (|x| - 0.5 delta) beyond."""
    ax = jnp.abs(x)
    return jnp.where(ax <= delta, 0.5 * x * x, delta * (ax - 0.5 * delta))


def loss_fn(
    params: Any,
    target_params: Any,
    q_apply: Callable[[Any, Any], jax.Array],
    obs: Any,
    action: jax.Array,
    reward: jax.Array,
    done: jax.Array,
    next_obs: Any,
    weights: jax.Array,
    gamma: jax.Array | float,
    double: bool,
) -> tuple[jax.Array, dict]:
    """mean_i w_i * huber(Q(s_i, a_i) - y_i), the importance-weighted Huber TD loss.
    q_apply(params, obs) -> [B, A]. Returns (loss, aux) with
    aux = {"td_error" [B], "q" [B] (Q(s, a)), "max_q" (scalar)}."""
    q = q_apply(params, obs)
    q_sa = jnp.take_along_axis(q, action[:, None].astype(jnp.int32), axis=-1)[:, 0]
    q_next_t = q_apply(target_params, next_obs)
    q_next_o = q_apply(params, next_obs) if double else q_next_t
    y = jax.lax.stop_gradient(
        td_target(reward, done, gamma, q_next_t, q_next_o, next_obs.mask, double)
    )
    td = q_sa - y
    loss = jnp.mean(weights * huber(td))
    aux = {"td_error": td, "q": q_sa, "max_q": jnp.mean(masked_max(q, obs.mask))}
    return loss, aux


def make_optimizer(learning_rate: jax.Array | float, max_grad_norm: float | None = None):
    """adam(learning_rate) with optional global-norm gradient clipping (static max_grad_norm).
    `learning_rate` may be a traced scalar (vmapped hyperparameter)."""
    import optax  # loads with the first training program (a search with a network needs none)

    adam = optax.adam(learning_rate)
    return (
        adam
        if max_grad_norm is None
        else optax.chain(optax.clip_by_global_norm(max_grad_norm), adam)
    )


def update_step(
    params: Any,
    target_params: Any,
    opt_state: Any,
    optimizer: optax.GradientTransformation,
    q_apply: Callable[[Any, Any], jax.Array],
    batch: tuple,
    weights: jax.Array,
    gamma: jax.Array | float,
    double: bool,
) -> tuple[Any, Any, jax.Array, dict]:
    """One gradient step. batch = (obs, action, reward, done, next_obs) with leading axis B.
    Returns (params, opt_state, loss, aux) with aux["td_error"] for the priority update."""
    obs, action, reward, done, next_obs = batch
    (loss, aux), grads = jax.value_and_grad(loss_fn, has_aux=True)(
        params, target_params, q_apply, obs, action, reward, done, next_obs, weights, gamma, double
    )
    import optax

    updates, opt_state = optimizer.update(grads, opt_state, params)
    return optax.apply_updates(params, updates), opt_state, loss, aux
