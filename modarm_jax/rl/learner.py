"""PureJaxRL-style (Double) DQN training for arm design: one jittable `train(key, hparams)` that
vmaps over seeds and hyperparameters, plus a chunked host driver with tqdm and checkpoint hooks.

One iteration = every one of `num_envs` environments takes one epsilon-greedy (masked) action,
the transitions enter the replay, then `updates_per_iteration` gradient steps run once
`step >= learning_starts` and the buffer holds a batch. Counters (`step`, epsilon schedule,
learning_starts, target sync) count iterations, i.e. actions per environment; with num_envs = 1
they are the paper's per-action counts. Epsilon schedule (linear, per iteration t):
eps_t = max(eps_end, eps_start - eps_decay * t), so the paper's 1 -> 0.1 at 1e-4 reaches 0.1
after 9000 of its 15000 actions. The target network is copied from the online one every
`target_sync_period` iterations.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from modarm_jax import program_cache
from modarm_jax.errors import ConfigError
from modarm_jax.host import check_instance
from modarm_jax.rl import dqn as dqn
from modarm_jax.rl import replay as replay
from modarm_jax.rl.checks import ENV_RANGES, HPARAM_RANGES, check_hparam, check_train_field
from modarm_jax.rl.env import (
    ActionTable,
    Env,
    EnvParams,
    EnvState,
    Obs,
    make_env,
    make_toy_reach_fn,
    toy_module_table,
)
from modarm_jax.rl.networks import QNetwork, network_from_params

__all__ = [
    "jitted",
    "TrainConfig",
    "HParams",
    "TrainState",
    "TrainFns",
    "PAPER_CONFIG",
    "PAPER_HPARAMS",
    "epsilon",
    "make_train",
    "make_train_fns",
    "compiler_options",
    "run_training",
    "summarize",
    "greedy_design",
]


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Static (shape-setting) training settings; hashable.

    Total iterations = num_rounds * actions_per_round; each iteration steps all num_envs
    environments once. chunk_size: iterations per jitted call of the host driver."""

    num_envs: int = 1
    num_rounds: int = 100
    actions_per_round: int = 150
    replay_capacity: int = 1_000_000
    batch_size: int = 12
    learning_starts: int = 120
    target_sync_period: int = 100
    updates_per_iteration: int = 1
    hidden: int = 128
    embed: int = 64
    algo: str = "ddqn_per"
    chunk_size: int = 1500
    max_grad_norm: float | None = None

    @property
    def num_iterations(self) -> int:
        return self.num_rounds * self.actions_per_round

    def __post_init__(self):
        for f in dataclasses.fields(self):
            check_train_field(f.name, getattr(self, f.name))
        if self.replay_capacity < self.num_envs:
            raise ConfigError(f"replay_capacity: must be >= num_envs ({self.num_envs}), got "
                              f"{self.replay_capacity}")  # fmt: skip


@struct.dataclass
class HParams:
    """Vmappable hyperparameters. eps_decay: per-iteration linear decrease of epsilon;
    priority_eps: eps in p = (|delta| + eps)^alpha; env: EnvParams (W_J, W_M, p_o, ...)."""

    learning_rate: float = 2.5e-4
    gamma: float = 0.95
    alpha: float = 0.4
    beta: float = 0.6
    eps_start: float = 1.0
    eps_end: float = 0.1
    eps_decay: float = 1e-4
    priority_eps: float = 1e-6
    env: EnvParams = struct.field(default_factory=EnvParams)


def check_hparams(hp) -> HParams:
    """hp when it is an HParams whose numbers are in range (ConfigError naming the field)."""
    check_instance("hparams", hp, HParams, ConfigError)
    for name in HPARAM_RANGES:
        check_hparam(name, getattr(hp, name), f"hparams.{name}")
    for name in ENV_RANGES:
        check_hparam(name, getattr(hp.env, name), f"hparams.env.{name}")
    return hp


PAPER_CONFIG = TrainConfig()  # Table 3: 100 rounds x 150 actions, replay 1e6, batch 12, ...
PAPER_HPARAMS = HParams()  # lr 2.5e-4, gamma 0.95, eps 1 -> 0.1 (1e-4), alpha 0.4, beta 0.6


@struct.dataclass
class TrainState:
    """Everything the loop carries (checkpointable between chunks)."""

    params: Any
    target_params: Any
    opt_state: Any
    replay: replay.ReplayState
    env_state: EnvState  # batched [num_envs]
    obs: Obs  # batched [num_envs]
    key: jax.Array
    step: jax.Array  # iterations done (int32)


@dataclasses.dataclass(frozen=True, eq=False)
class TrainFns:
    """init(key, hp) -> TrainState; run(state, hp, length) -> (state, metrics [length]);
    train(key, hp) -> (state, metrics [num_iterations]); network; env."""

    init: Callable
    run: Callable
    train: Callable
    network: QNetwork
    env: Env


def epsilon(hp: HParams, step: jax.Array) -> jax.Array:
    """Linear schedule max(eps_end, eps_start - eps_decay * step)."""
    return jnp.maximum(hp.eps_end, hp.eps_start - hp.eps_decay * step)


@functools.cache
def _default_env() -> Env:
    """The toy library's environment with the toy reach test (make_train_fns' default)."""
    table, lengths = toy_module_table()
    return make_env(table, make_toy_reach_fn(table, lengths))


def _iteration_metrics(loss, learned, q, mask, max_q_batch, done, reward, success, eps) -> dict:
    """One iteration's metrics: the mean loss and batch max Q of its gradient steps, whether it
    learned, the mean max Q over valid actions of the acting envs, the number of episodes that
    ended, the sum of their returns and their successes, and epsilon."""
    return {
        "loss": loss,
        "learned": learned,
        "max_q": jnp.mean(dqn.masked_max(q, mask)),
        "max_q_batch": max_q_batch,
        "episodes": jnp.sum(done),
        "return_sum": jnp.sum(jnp.where(done, reward, 0.0)),
        "successes": jnp.sum(success),
        "epsilon": eps,
    }


def make_train_fns(config: TrainConfig, env: Env | None = None) -> TrainFns:
    """Build the pure training functions. env=None uses the toy library and toy reach_fn."""
    env = _default_env() if env is None else env
    double, prioritized = dqn.algo_flags(config.algo)
    net = QNetwork(num_modules=env.num_actions, hidden=config.hidden, embed=config.embed)
    example = replay.transition_example(env.num_slots, env.grid_shape)
    E, B = config.num_envs, config.batch_size

    # --- phase: network and optimiser ---
    def q_apply(params, obs: Obs) -> jax.Array:
        return net.apply(params, obs.config, obs.task, obs.occupancy)

    def optimizer(hp: HParams):
        return dqn.make_optimizer(hp.learning_rate, config.max_grad_norm)

    # --- phase: init ---
    def init(key: jax.Array, hp: HParams) -> TrainState:
        k_net, k_env, key = jax.random.split(key, 3)
        obs, env_state = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(k_env, E), hp.env)
        obs0 = jax.tree.map(lambda x: x[0], obs)
        params = net.init(k_net, obs0.config, obs0.task, obs0.occupancy)
        return TrainState(
            params=params,
            target_params=params,
            opt_state=optimizer(hp).init(params),
            replay=replay.init(config.replay_capacity, example, prioritized=prioritized),
            env_state=env_state,
            obs=obs,
            key=key,
            step=jnp.zeros((), jnp.int32),
        )

    # --- phase: learn (gradient steps on replayed batches) ---
    def learn(params, target_params, opt_state, rep, key, hp: HParams, active):
        """`updates_per_iteration` gradient steps; where `active` is False they are computed
        and then dropped. Only the read of the sampled items sits in a lax.cond: passing the
        networks or the replay through a cond makes XLA:CPU copy them (the 1e6 replay's tree
        is 8 MB), and without a cond it fuses `replay.add`'s write into this read, which then
        needs the old buffer: a copy of the whole replay every iteration."""
        empty = jax.tree.map(lambda x: jnp.zeros((B, *x.shape[1:]), x.dtype), rep.storage)

        def one(carry, k):
            params, opt_state, rep = carry
            idx, w = replay.sample_slots(rep, k, B, hp.beta)
            items = jax.lax.cond(active, lambda: replay.items(rep, idx), lambda: empty)
            batch = jax.vmap(
                lambda it: replay.decode_transition(it, env.grid_shape, env.action_mask)
            )(items)
            new_params, new_opt, loss, aux = dqn.update_step(
                params, target_params, opt_state, optimizer(hp), q_apply, batch, w, hp.gamma, double
            )
            params, opt_state = jax.tree.map(
                lambda a, b: jnp.where(active, a, b), (new_params, new_opt), (params, opt_state)
            )
            rep = replay.update_priorities(
                rep, idx, aux["td_error"], hp.alpha, hp.priority_eps, where=active
            )
            return (params, opt_state, rep), (loss, aux["max_q"])

        n_up = config.updates_per_iteration
        keys = key[None] if n_up == 1 else jax.random.split(key, n_up)
        (params, opt_state, rep), (loss, max_q) = jax.lax.scan(one, (params, opt_state, rep), keys)
        zero = jnp.zeros(())
        return (
            params, opt_state, rep,
            jnp.where(active, jnp.mean(loss), zero), jnp.where(active, jnp.mean(max_q), zero),
        )  # fmt: skip

    # --- phase: iteration (act in every env, store, learn, sync the target) ---
    def iteration(state: TrainState, hp: HParams) -> tuple[TrainState, dict]:
        # few PRNG calls: each one costs ~0.5 s of XLA compile time on CPU
        key, k_act, k_step, k_learn = jax.random.split(state.key, 4)
        obs = state.obs
        eps = epsilon(hp, state.step)
        q = q_apply(state.params, obs)
        greedy = dqn.masked_argmax(q, obs.mask)
        u = jax.random.uniform(k_act, (E, env.num_actions + 1))
        rand = dqn.masked_argmax(u[:, 1:], obs.mask)  # uniform over valid actions
        action = jnp.where(u[:, 0] < eps, rand, greedy)
        next_obs, env_state, reward, done, info = env.step_batch(
            jax.random.split(k_step, E), state.env_state, action, hp.env
        )
        items = jax.vmap(replay.encode_transition)(obs, action, reward, done)
        rep = replay.add(state.replay, items)

        can_learn = (state.step >= config.learning_starts) & (rep.size >= B)

        params, opt_state, rep, loss, max_q_batch = learn(
            state.params, state.target_params, state.opt_state, rep, k_learn, hp, can_learn
        )
        step = state.step + 1
        import optax  # loads with the first training program (see dqn.make_optimizer)

        target = optax.periodic_update(params, state.target_params, step, config.target_sync_period)
        new_state = state.replace(
            params=params,
            target_params=target,
            opt_state=opt_state,
            replay=rep,
            env_state=env_state,
            obs=next_obs,
            key=key,
            step=step,
        )
        metrics = _iteration_metrics(
            loss, can_learn, q, obs.mask, max_q_batch, done, reward, info["success"], eps
        )
        return new_state, metrics

    # --- phase: loop ---
    def run(state: TrainState, hp: HParams, length: int) -> tuple[TrainState, dict]:
        return jax.lax.scan(lambda s, _: iteration(s, hp), state, None, length=length)

    def train(key: jax.Array, hp: HParams) -> tuple[TrainState, dict]:
        return run(init(key, hp), hp, config.num_iterations)

    return TrainFns(init=init, run=run, train=train, network=net, env=env)


def make_train(config: TrainConfig, env: Env | None = None) -> Callable:
    """train(key, hparams) -> (TrainState, metrics dict of [num_iterations] arrays); pure and
    jittable, e.g. jax.jit(jax.vmap(jax.vmap(train, in_axes=(0, None)), in_axes=(None, 0)))."""
    check_instance("config", config, TrainConfig, ConfigError)
    return make_train_fns(config, env).train


def summarize(metrics: dict) -> dict:
    """Host-side reduction of per-iteration metrics (numpy) to chunk means."""
    m = {k: np.asarray(v) for k, v in metrics.items()}
    learned = m["learned"].astype(bool)
    episodes = m["episodes"].sum()
    return {
        "loss": float(m["loss"][learned].mean()) if learned.any() else float("nan"),
        "max_q": float(m["max_q"].mean()),
        "episode_reward": float(m["return_sum"].sum() / episodes) if episodes else float("nan"),
        "success": float(m["successes"].sum() / episodes) if episodes else float("nan"),
        "episodes": int(episodes),
        "epsilon": float(m["epsilon"][-1]),
    }


def compiler_options() -> dict | None:
    """XLA options for the training programs: on CPU, LLVM at -O1 instead of the default -O3
    (None elsewhere). The loop's many small kernels cost their launch rather than their code,
    so -O1 runs them as fast and compiles them faster; the training state comes out bitwise the
    same as with -O3 (metric means may differ in the last bit)."""
    if jax.default_backend() != "cpu":
        return None
    return {"xla_backend_optimization_level": 1}


@functools.lru_cache(maxsize=8)
def jitted(config: TrainConfig, env: Env) -> tuple[Callable, Callable]:
    """The jitted (init, run) of make_train_fns(config, env), compiled with compiler_options():
    init(key, hp) -> TrainState; run(state, hp, length) -> (state, metrics [length]), with
    `length` static and `state` donated (its buffers are reused for the result). Cached per
    (config, env identity), so repeated drivers and load_checkpoint reuse the compilations."""
    fns = make_train_fns(config, env)
    opts = compiler_options()
    return (
        jax.jit(fns.init, compiler_options=opts),
        jax.jit(fns.run, static_argnums=2, donate_argnums=0, compiler_options=opts),
    )


def run_training(
    config: TrainConfig,
    hparams: HParams,
    key: jax.Array,
    callback: Callable[[int, TrainState, dict, dict], None] | None = None,
    env: Env | None = None,
    state: TrainState | None = None,
    progress: bool = True,
) -> tuple[TrainState, list[dict]]:
    """Host driver: run `config.num_iterations` iterations in jitted chunks of `chunk_size`
    (the last one may be shorter), with a tqdm bar. After each chunk, callback(chunk_index,
    state, summary, metrics) is called (metrics: per-iteration numpy arrays of the chunk), e.g.
    to checkpoint; the state is donated to the next chunk, so copy what you keep with
    jax.device_get. Pass `state` to resume; its `step` is respected.
    Returns (final state, list of per-chunk summaries incl. "steps" and "steps_per_s")."""
    from tqdm.auto import tqdm

    check_instance("config", config, TrainConfig, ConfigError)
    check_hparams(hparams)
    key = program_cache.as_key(key)
    init, run = jitted(config, _default_env() if env is None else env)
    if state is None:
        state = init(key, hparams)
    done_iters = int(state.step)
    history: list[dict] = []
    bar = tqdm(total=config.num_iterations, initial=done_iters, disable=not progress, unit="it")
    chunk = 0
    while done_iters < config.num_iterations:
        length = min(config.chunk_size, config.num_iterations - done_iters)
        t0 = time.perf_counter()
        state, metrics = run(state, hparams, length)
        metrics = jax.device_get(metrics)
        dt = time.perf_counter() - t0
        done_iters += length
        summary = summarize(metrics)
        summary.update(steps=done_iters, steps_per_s=length * config.num_envs / dt)
        history.append(summary)
        bar.update(length)
        bar.set_postfix(
            reward=f"{summary['episode_reward']:.2f}",
            success=f"{summary['success']:.2f}",
            loss=f"{summary['loss']:.3g}",
        )
        if callback is not None:
            callback(chunk, state, summary, metrics)
        chunk += 1
    bar.close()
    return state, history


def greedy_design(
    params: Any,
    table: ActionTable,
    task: jax.Array,
    occupancy: jax.Array,
    network: QNetwork | None = None,
) -> jax.Array:
    """Roll out the greedy (masked argmax) policy for one task [6] (target position [m],
    unit direction) and occupancy grid [8, 8, 4] bool. Returns config [Nmax] int32 (-1 padded);
    stops after an end-effector or at Nmax. Jittable; the network is inferred from params."""
    net = network_from_params(params) if network is None else network
    m = table.num_modules
    p = params["params"] if "params" in params else params
    num_slots = int(p["embed_config"]["kernel"].shape[0]) // m
    env = make_env(table, lambda *a: jnp.bool_(False), num_slots=num_slots)
    task = jnp.asarray(task, jnp.float32).reshape(6)
    occupancy = jnp.asarray(occupancy, jnp.bool_)

    def body(config, _):
        mask = env.action_mask(config)
        q = net.apply(params, config, task, occupancy)
        a = dqn.masked_argmax(q, mask)
        n = jnp.sum(config >= 0)
        write = jnp.any(mask) & (jnp.arange(num_slots) == n)
        return jnp.where(write, a, config), None

    config0 = jnp.full((num_slots,), -1, jnp.int32)
    config, _ = jax.lax.scan(body, config0, None, length=num_slots)
    return config
