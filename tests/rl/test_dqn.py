"""(Double) DQN targets, masking, loss and update on hand-worked numbers."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from modarm_jax.rl import Obs, dqn

# Hand-worked batch of 4 next states, 3 actions, gamma = 0.5.
Q_ONLINE = jnp.array([[1.0, 5.0, 3.0], [2.0, 0.0, 4.0], [9.0, 9.0, 9.0], [1.0, 2.0, 3.0]])
Q_TARGET = jnp.array([[10.0, 20.0, 5.0], [7.0, 8.0, 9.0], [jnp.inf, 1.0, 1.0], [4.0, 5.0, 6.0]])
MASK = jnp.array([[1, 0, 1], [1, 1, 0], [0, 0, 0], [0, 0, 0]], bool)
REWARD = jnp.array([1.0, 2.0, -1.0, 0.5])
DONE = jnp.array([False, False, True, False])


def test_masked_argmax_and_max():
    np.testing.assert_array_equal(dqn.masked_argmax(Q_ONLINE, MASK)[:2], [2, 0])  # not 1, 2
    np.testing.assert_array_equal(dqn.masked_max(Q_TARGET, MASK), [10.0, 8.0, 0.0, 0.0])
    assert int(dqn.masked_argmax(Q_ONLINE[2], MASK[2])) == 0  # all invalid: index 0, no crash


def test_double_dqn_target_by_hand():
    y = dqn.td_target(REWARD, DONE, 0.5, Q_TARGET, Q_ONLINE, MASK, double=True)
    # row 0: argmax_valid Q_online = 2 -> Q_target 5 -> 1 + 0.5 * 5
    # row 1: argmax_valid Q_online = 0 -> Q_target 7 -> 2 + 0.5 * 7
    # row 2: terminal (and no valid action, inf in Q_target) -> r
    # row 3: no valid action at s' -> no bootstrap -> r
    np.testing.assert_allclose(y, [3.5, 5.5, -1.0, 0.5])


def test_dqn_target_by_hand():
    y = dqn.td_target(REWARD, DONE, 0.5, Q_TARGET, Q_ONLINE, MASK, double=False)
    # row 0: max over {10, 5} = 10 -> 6; row 1: max over {7, 8} = 8 -> 6
    np.testing.assert_allclose(y, [6.0, 6.0, -1.0, 0.5])


def test_terminal_all_masked_never_nan():
    q = jnp.full((2, 3), -jnp.inf)
    mask = jnp.zeros((2, 3), bool)
    for double in (False, True):
        y = dqn.td_target(jnp.array([1.0, 2.0]), jnp.array([True, False]), 0.9, q, q, mask, double)
        np.testing.assert_array_equal(y, [1.0, 2.0])


def test_huber_and_weighted_loss_by_hand():
    np.testing.assert_allclose(dqn.huber(jnp.array([0.5, -2.0, 1.0])), [0.125, 1.5, 0.5])

    # tabular Q: params["q"][state id], state id stored in obs.config[:, 0]
    def q_apply(params, obs):
        return params["q"][obs.config[:, 0]]

    def obs_of(ids, mask):
        n = len(ids)
        return Obs(
            config=jnp.array(ids)[:, None],
            task=jnp.zeros((n, 6)),
            occupancy=jnp.zeros((n, 1), bool),
            mask=jnp.array(mask, bool),
        )

    params = {"q": jnp.array([[1.0, 2.0], [3.0, 0.0], [10.0, 4.0]])}
    target = {"q": jnp.array([[0.0, 0.0], [1.0, 6.0], [2.0, 8.0]])}
    obs = obs_of([0, 0], [[1, 1], [1, 1]])
    nxt = obs_of([1, 2], [[1, 1], [0, 1]])
    action = jnp.array([1, 0])
    reward = jnp.array([0.0, 1.0])
    done = jnp.array([False, True])
    w = jnp.array([1.0, 0.5])
    loss, aux = dqn.loss_fn(params, target, q_apply, obs, action, reward, done, nxt, w, 0.5, True)
    # row 0: Q(s,1) = 2; DDQN: online argmax at s'=1 is 0 -> target 1 -> y = 0.5 -> td = 1.5
    # row 1: Q(s,0) = 1; terminal -> y = 1 -> td = 0
    np.testing.assert_allclose(aux["td_error"], [1.5, 0.0])
    np.testing.assert_allclose(loss, (1.0 * 1.0 + 0.5 * 0.0) / 2)  # huber(1.5) = 1.0
    loss, aux = dqn.loss_fn(params, target, q_apply, obs, action, reward, done, nxt, w, 0.5, False)
    # DQN: max target at s'=1 is 6 -> y = 3 -> td = -1 -> huber 0.5
    np.testing.assert_allclose(aux["td_error"], [-1.0, 0.0])
    np.testing.assert_allclose(loss, 0.25)
    opt = dqn.make_optimizer(0.1)
    new, _, _, _ = dqn.update_step(
        params,
        target,
        opt.init(params),
        opt,
        q_apply,
        (obs, action, reward, done, nxt),
        w,
        0.5,
        True,
    )
    assert float(new["q"][0, 1]) < 2.0  # Q(s, 1) moved towards its target 0.5
    np.testing.assert_array_equal(new["q"][2], params["q"][2])  # terminal row: no gradient


def test_algo_flags():
    assert dqn.algo_flags("dqn") == (False, False)
    assert dqn.algo_flags("ddqn") == (True, False)
    assert dqn.algo_flags("ddqn_per") == (True, True)
    with pytest.raises(ValueError):
        dqn.algo_flags("per")
