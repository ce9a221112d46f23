"""Run directories on disk: the run configuration (config.json), loading a run's TrainState
(checkpoint.msgpack) or its online Q-network parameters alone (params.msgpack), and the
fingerprint of the tasks a run trains on."""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path
from typing import Any

import jax
import numpy as np
from flax import serialization

from modarm_jax.errors import ModarmError
from modarm_jax.host import as_path, atomic_write, to_jsonable
from modarm_jax.library import Library, load_library
from modarm_jax.rl.design_env import make_design_env
from modarm_jax.rl.env import Env, EnvParams
from modarm_jax.rl.learner import HParams, TrainConfig, TrainState, jitted
from modarm_jax.tasks import tasks_occupancy

__all__ = ["Checkpoint", "load_checkpoint", "load_params"]


@dataclasses.dataclass
class Checkpoint:
    """A loaded run: config, hparams, library path, module names and the TrainState."""

    path: Path
    config: TrainConfig
    hparams: HParams
    library_path: Path
    module_names: list[str]
    seed: int
    state: TrainState | None
    tasks: str | None = None  # fingerprint of the training tasks (None: random tasks)
    library_hash: str | None = None  # library_fingerprint (None: a run written without it)


def library_fingerprint(library: Library) -> str:
    """A short hash of the library's modules: each name and its URDF's bytes."""
    h = hashlib.sha256()
    for m in sorted(library.modules, key=lambda m: m.name):
        h.update(m.name.encode() + b"\0" + Path(m.path).read_bytes() + b"\0")
    return h.hexdigest()[:16]


def tasks_fingerprint(tasks) -> str | None:
    """A short hash of the tasks a run trains on (None: random tasks)."""
    if tasks is None:
        return None
    h = hashlib.sha256()
    for x in (tasks.position, tasks.direction, tasks_occupancy(tasks)):
        h.update(np.ascontiguousarray(np.asarray(x, np.float32)).tobytes())
    return h.hexdigest()[:16]


def write_config(out: Path, config, hp, library: Library, seed: int, tasks=None) -> None:
    """Write `out`/config.json: TrainConfig, HParams, library folder, module names and the
    fingerprint of their URDFs, seed, the tasks' fingerprint and the JAX version."""
    meta = {
        "config": dataclasses.asdict(config),
        "hparams": to_jsonable(hp),
        "library": str(Path(library.path).resolve()),
        "modules": list(library.names),
        "library_hash": library_fingerprint(library),
        "seed": seed,
        "tasks": tasks_fingerprint(tasks),
        "jax": jax.__version__,
    }
    atomic_write(out / "config.json", (json.dumps(meta, indent=2) + "\n").encode())


def _hparams_from_json(d: dict) -> HParams:
    env = EnvParams(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.pop("env").items()})
    return HParams(**d, env=env)


def _read_config(path: Path) -> Checkpoint:
    """The Checkpoint of `path`/config.json, without state."""
    cfg_file = path / "config.json"
    if not cfg_file.exists():
        raise ModarmError(f"{path}: not a training run directory (no config.json)")
    try:
        meta = json.loads(cfg_file.read_text())
        config = TrainConfig(**meta["config"])
        hp = _hparams_from_json(dict(meta["hparams"]))
        return Checkpoint(
            path, config, hp, Path(meta["library"]), list(meta["modules"]), int(meta["seed"]),
            None, meta.get("tasks"), meta.get("library_hash"),
        )  # fmt: skip
    except (ValueError, KeyError, TypeError) as e:
        raise ModarmError(f"{cfg_file}: malformed run configuration ({e!r})") from None


def load_checkpoint(
    path: str | Path, with_state: bool = True, env: Env | None = None
) -> Checkpoint:
    """Read a run directory written by train_design (raises ModarmError if incomplete)."""
    path = as_path("path", path)
    ck = _read_config(path)
    if with_state:
        blob = path / "checkpoint.msgpack"
        if not blob.exists():
            raise ModarmError(f"{path}: no checkpoint.msgpack yet")
        if env is None:
            env, _ = make_design_env(load_library(ck.library_path))
        init, _ = jitted(ck.config, env)
        template = jax.eval_shape(init, jax.random.PRNGKey(0), ck.hparams)
        template = jax.tree.map(lambda s: np.zeros(s.shape, s.dtype), template)
        try:
            ck.state = serialization.from_bytes(template, blob.read_bytes())
        except (ValueError, KeyError, TypeError) as e:
            raise ModarmError(f"{blob}: does not match config.json / the library ({e})") from None
    return ck


def load_params(path: str | Path, library: Library | None = None) -> tuple[Any, Checkpoint]:
    """The trained online Q-network parameters of a run directory (params.msgpack, or the
    params of checkpoint.msgpack), without building the environment. With `library`, checks
    that the run was trained on the same module names (ModarmError otherwise)."""
    ck = load_checkpoint(path, with_state=False)
    if library is not None and list(library.names) != ck.module_names:
        raise ModarmError(
            f"{ck.path}: the checkpoint was trained on modules {ck.module_names}, the library "
            f"{library.path} has {list(library.names)}"
        )
    blob, full = ck.path / "params.msgpack", ck.path / "checkpoint.msgpack"
    if blob.exists() and (not full.exists() or blob.stat().st_mtime >= full.stat().st_mtime):
        params = serialization.msgpack_restore(blob.read_bytes())
    elif full.exists():
        params = serialization.msgpack_restore(full.read_bytes())["params"]
    else:
        raise ModarmError(f"{ck.path}: no params.msgpack / checkpoint.msgpack yet")
    return params, ck
