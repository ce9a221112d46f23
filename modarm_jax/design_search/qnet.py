"""Q-networks for the Q-guided search: a beam_search Q-function from trained parameters, from
a training run folder or trained on the spot, and the ddqn method (the beam's designs, then a
local search toward lighter designs and a seeded GA)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from modarm_jax import program_cache
from modarm_jax.design_search.beam import QFn, TaskFeatures, beam_search
from modarm_jax.design_search.methods import GAConfig, run_ga, run_lighten
from modarm_jax.design_search.scorer import Scorer, ranked, score_new
from modarm_jax.errors import ModarmError
from modarm_jax.library import Library
from modarm_jax.tasks import Tasks

__all__ = ["network_q_fn"]


def network_q_fn(params, network=None) -> QFn:
    """q_fn for beam_search from trained QNetwork parameters: Q averaged over the tasks (the
    features' weights)."""
    from modarm_jax.rl import network_from_params

    net = network_from_params(params) if network is None else network

    def q_values(params, partial: jax.Array, feats: TaskFeatures) -> jax.Array:
        B, T = partial.shape[0], feats.task.shape[0]
        c = jnp.broadcast_to(partial[:, None, :], (B, T, partial.shape[-1]))
        t = jnp.broadcast_to(feats.task[None], (B, T, 6))
        o = jnp.broadcast_to(feats.occupancy[None], (B, T, *feats.occupancy.shape[1:]))
        return jnp.einsum("btm,t->bm", net.apply(params, c, t, o), feats.weight)

    def q_fn(partial: jax.Array, feats: TaskFeatures) -> jax.Array:
        return program_cache.call("q_values", q_values, (params, partial, feats), static=repr(net))

    return q_fn


def run_ddqn(
    sc: Scorer,
    library: Library,
    max_modules: int,
    feats,
    q_fn,
    beam_width: int,
    refine: float,
    rng: np.random.Generator,
    ga: GAConfig,
) -> None:
    """Score the greedy design (beam width 1) first, then the beam's designs in Q order; with
    refine > 0 the beam gets (1 - refine) of the budget, then a local search toward lighter
    designs from the best three (run_lighten) and a GA started from the best designs
    (crossover, insert / delete / replace a module) spend the rest."""
    fol = library.follow_matrix if library.has_connector_rules else None
    beam_budget = max(1, int(round(sc.budget * (1.0 - refine))))
    greedy = beam_search(q_fn, sc.tables, feats, 1, max_modules, max_candidates=1, follow=fol)
    res = beam_search(
        q_fn, sc.tables, feats, beam_width, max_modules, max_candidates=beam_budget, follow=fol
    )
    rows = [*greedy.modules, *res.modules]
    names = [tuple(library.names[i] for i in row if i >= 0) for row in rows]
    score_new(sc, names[:beam_budget])
    if refine > 0 and sc.remaining > 0:
        run_lighten(sc, library)
    if refine > 0 and sc.remaining > 0:
        run_ga(sc, library, max_modules, rng, ga, seeds=[d for d, _ in ranked(sc)])


_Q_FNS: dict = {}  # (run folder, params mtime) -> q_fn, so repeated searches reuse the compile


def checkpoint_q_fn(checkpoint, library: Library) -> QFn:
    """network_q_fn of a `modarm train` run folder's parameters (kept while the files are
    unchanged)."""
    from modarm_jax.rl import load_params

    params, ck = load_params(checkpoint, library)  # ModarmError if missing / other modules
    key = tuple(
        (str(f.resolve()), f.stat().st_mtime_ns)
        for f in (ck.path / "params.msgpack", ck.path / "checkpoint.msgpack")
        if f.exists()
    )
    if key not in _Q_FNS:
        _Q_FNS.clear()
        _Q_FNS[key] = network_q_fn(jax.device_put(params))
    return _Q_FNS[key]


def train_q_fn(tasks: Tasks, library: Library, train_preset: str, seed: int, progress) -> QFn:
    """Train a Q-network on the tasks (train_design into a temporary folder)."""
    import tempfile

    from modarm_jax.rl import load_params, preset, train_design

    config, hp = preset(train_preset)
    with tempfile.TemporaryDirectory(prefix="modarm_train_") as d:
        train_design(
            d, library, config, hp, seed=seed, resume=False, tasks=tasks,
            progress=bool(progress), checkpoint_every_s=float("inf"),
        )  # fmt: skip
        params, _ = load_params(d, library)
    return network_q_fn(jax.tree.map(jnp.asarray, params))


class QSource(NamedTuple):
    """The Q-function of a ddqn search (None for the other methods), the run folder it came
    from, the time spent training it on the spot [s] and the note saying which it is."""

    q_fn: QFn | None
    checkpoint: str | Path | None
    train_time: float
    note: str | None


def resolve_q_fn(
    method: str,
    q_fn: QFn | None,
    checkpoint: str | Path | None,
    train_preset: str,
    tasks: Tasks,
    library: Library,
    seed: int | None,
    progress: bool | None,
) -> QSource:
    """The Q-function of a ddqn search: q_fn as given, else the one of `checkpoint`, else with
    train_preset "bundled" the library's networks/ddqn_per, else one trained first on the tasks
    with that preset."""
    if method == "ddqn" and q_fn is None and checkpoint is None and train_preset == "bundled":
        bundled = Path(library.path) / "networks" / "ddqn_per"
        if not (bundled / "config.json").exists():
            raise ModarmError(
                f"search: the library {library.path} has no networks/ddqn_per; give a "
                "checkpoint, or a train_preset to train one on these tasks"
            )
        checkpoint = bundled
    if method != "ddqn" or q_fn is not None:
        return QSource(q_fn, checkpoint, 0.0, None)
    if checkpoint is not None:
        note = f"Q-network of the run {checkpoint}"
        return QSource(checkpoint_q_fn(checkpoint, library), checkpoint, 0.0, note)
    t_train = time.perf_counter()
    trained = train_q_fn(tasks, library, train_preset, 0 if seed is None else seed, progress)
    train_time = time.perf_counter() - t_train
    note = (
        f"Q-network trained on these tasks first ({train_preset} preset, "
        f"{train_time:.1f} s, not in the search time)"
    )
    return QSource(trained, None, train_time, note)
