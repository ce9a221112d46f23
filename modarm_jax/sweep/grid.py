"""Grid files: the TOML format read and validated into a `Sweep` (every error a SweepError
naming the file, the field and the value, before anything is compiled)."""

from __future__ import annotations

import dataclasses
import itertools
import math
import re
import tomllib
from pathlib import Path
from typing import Any

from modarm_jax.errors import ModarmError
from modarm_jax.host import as_path, check_number, read_input_text
from modarm_jax.rl import PRESETS, EnvParams, HParams, TrainConfig, hparams_for_tasks
from modarm_jax.rl.checks import ENV_RANGES, HPARAM_RANGES, check_hparam, check_train_field
from modarm_jax.tasks import load_tasks

__all__ = [
    "SweepError",
    "EvalSpec",
    "Sweep",
    "load_sweep",
]

PER_ONLY = ("alpha", "beta", "priority_eps")  # no effect without prioritized replay
_CONFIG = {f.name: f for f in dataclasses.fields(TrainConfig)}
_HP = {f.name for f in dataclasses.fields(HParams)} - {"env"}
_ENV = {f.name for f in dataclasses.fields(EnvParams)}
_VEC_ENV = {"target_low", "target_high"}
_TOP_KEYS = {"name", "preset", "library", "seeds", "block", "ik_restarts", "train_tasks",
             "config", "hparams", "grid", "eval", "plot"}  # fmt: skip
_EVAL_KEYS = {"tasks", "seed", "p_o", "eps_p", "eps_n", "restarts", "final_rounds"}
_PLOT_KEYS = {"heatmap"}


class SweepError(ModarmError):
    """A malformed grid file (names the file, the field and the value) or sweep folder."""


@dataclasses.dataclass(frozen=True)
class EvalSpec:
    """Held-out evaluation: `tasks` random tasks (sample_tasks with `seed`, p_o, eps_p [m],
    eps_n) or the tasks of a task file (a path); the greedy design of every point on every task
    is scored with the batched IK (`restarts` starts). final_rounds: the last rounds whose
    episodes give the final average reward and training success."""

    tasks: int | str = 32
    seed: int = 1000
    p_o: float = 0.005
    eps_p: float = 0.1
    eps_n: float = 0.1
    restarts: int = 8
    final_rounds: int = 10


@dataclasses.dataclass(frozen=True)
class Sweep:
    """A parsed grid file. grids: sub-grids, each a tuple of (axis, values); config / hparams:
    the preset with the file's [config] / [hparams] applied (the base of every point)."""

    path: Path
    name: str
    preset: str
    library: Path | None
    seeds: tuple[int, ...]
    block: int
    ik_restarts: int
    train_tasks: Path | None
    config: TrainConfig
    hparams: HParams
    grids: tuple[tuple[tuple[str, tuple], ...], ...]
    eval: EvalSpec
    heatmap: tuple[str, str] | None

    @property
    def axes(self) -> list[str]:
        """Every axis name, in order of first appearance."""
        return list(dict.fromkeys(a for g in self.grids for a, _ in g))


# ------------------------------------------------------------------------------ field values


def field_kind(name: str) -> str | None:
    """Which part of a point a field sets: "config" (TrainConfig, static), "hp" (HParams),
    "env" (EnvParams), or None for an unknown name."""
    if name in _CONFIG:
        return "config"
    if name in _HP:
        return "hp"
    if name in _ENV:
        return "env"
    return None


def _is_num(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _value(file: Path, where: str, name: str, v):
    """Check one value of field `name` (ints for shape fields, an algo name, finite numbers);
    returns it normalised (floats for hyperparameters, tuples for vectors)."""

    def bad(why: str) -> SweepError:
        return SweepError(f"{file}: {where} {name} = {v!r}: {why}")

    try:
        if name in _CONFIG:
            check_train_field(name, v)  # the TrainConfig rule
            return float(v) if name == "max_grad_norm" else v
        if name in HPARAM_RANGES or name in ENV_RANGES:
            check_hparam(name, v, error=SweepError)
    except ModarmError as e:
        raise bad(str(e).split(": ", 1)[-1]) from None
    if name in _VEC_ENV:
        if not (isinstance(v, list) and len(v) == 3 and all(_is_num(x) for x in v)):
            raise bad("expected a list of 3 numbers [m]")
        return tuple(float(x) for x in v)
    if not _is_num(v):
        raise bad("expected a finite number")
    return float(v)


def _table(file: Path, data: dict, key: str) -> dict:
    t = data.get(key, {})
    if not isinstance(t, dict):
        raise SweepError(f"{file}: {key} must be a table ([{key}]), got {t!r}")
    return t


def _known(file: Path, where: str, table: dict, keys: set[str]) -> None:
    for k, v in table.items():
        if k not in keys:
            raise SweepError(f"{file}: {where}unknown key {k!r} (= {v!r}); known: {sorted(keys)}")


def apply_values(config: TrainConfig, hp: HParams, values: dict) -> tuple[TrainConfig, HParams]:
    """config / hp with already validated field values set."""
    c = {k: v for k, v in values.items() if field_kind(k) == "config"}
    h = {k: v for k, v in values.items() if field_kind(k) == "hp"}
    e = {k: v for k, v in values.items() if field_kind(k) == "env"}
    return dataclasses.replace(config, **c), hp.replace(**h, env=hp.env.replace(**e))


# ------------------------------------------------------------------- the grid file, in steps


def _read_grid_file(file: Path) -> dict:
    """The parsed TOML, with no unknown top-level key."""
    text = read_input_text(file, SweepError)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise SweepError(f"{file}: not valid TOML ({e})") from None
    _known(file, "", data, _TOP_KEYS)
    return data


def _name_and_preset(file: Path, data: dict) -> tuple[str, str]:
    name = data.get("name", file.stem)
    if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z0-9_.-]+", name):
        raise SweepError(f"{file}: name = {name!r}: expected letters, digits, '_', '.' or '-'")
    preset = data.get("preset", "paper")
    if preset not in PRESETS:
        raise SweepError(f"{file}: preset = {preset!r}: choose from {sorted(PRESETS)}")
    return name, preset


def _seeds(file: Path, data: dict) -> list[int]:
    seeds = data.get("seeds", 1)
    if isinstance(seeds, int) and not isinstance(seeds, bool) and seeds >= 1:
        seeds = list(range(seeds))
    if not (
        isinstance(seeds, list)
        and seeds
        and all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in seeds)
        and len(set(seeds)) == len(seeds)
    ):
        raise SweepError(
            f"{file}: seeds = {data.get('seeds')!r}: expected a count >= 1 or a list of distinct "
            "integers >= 0"
        )
    return seeds


def _counts(file: Path, data: dict) -> dict[str, int]:
    """block and ik_restarts (integers >= 1)."""
    ints = {}
    for key, default in (("block", 16), ("ik_restarts", 4)):
        v = data.get(key, default)
        if not isinstance(v, int) or isinstance(v, bool) or v < 1:
            raise SweepError(f"{file}: {key} = {v!r}: expected an integer >= 1")
        ints[key] = v
    return ints


def _paths(file: Path, data: dict, here: Path) -> dict[str, Path | None]:
    """library and train_tasks, relative to the grid file's folder."""
    paths = {}
    for key in ("library", "train_tasks"):
        v = data.get(key)
        if v is not None and not isinstance(v, str):
            raise SweepError(f"{file}: {key} = {v!r}: expected a path (string)")
        paths[key] = None if v is None else (here / v)
    return paths


def _train_tasks_hparams(file: Path, data: dict, path: Path | None, hp: HParams) -> HParams:
    """hp with the training tasks' tolerances, as `modarm train --tasks` (overridable)."""
    if path is None:
        return hp
    try:
        train_tasks = load_tasks(path)
    except ModarmError as e:
        raise SweepError(f"{file}: train_tasks = {data['train_tasks']!r}: {e}") from None
    return hparams_for_tasks(hp, train_tasks)


def _fixed_values(file: Path, data: dict) -> dict[str, Any]:
    """The validated fields of [config] and [hparams] (set for every point)."""
    fixed: dict[str, Any] = {}
    for section, kinds in (("config", ("config",)), ("hparams", ("hp", "env"))):
        for k, v in _table(file, data, section).items():
            field = k.removeprefix("env.")
            if field_kind(field) not in kinds:
                raise SweepError(f"{file}: [{section}] unknown field {k!r} (value {v!r})")
            fixed[field] = _value(file, f"[{section}]", field, v)
    return fixed


def _axis(file: Path, where: str, k: str, vals, fixed: dict) -> tuple[str, tuple]:
    """One grid axis `k = [values]` as (field, normalised values)."""
    field = k.removeprefix("env.")
    if field_kind(field) is None:
        hint = " (use seeds = ...)" if field == "seed" else ""
        raise SweepError(f"{file}: {where} unknown field {k!r} (value {vals!r}){hint}")
    if field in fixed:
        raise SweepError(f"{file}: {where} {k} is also fixed in [config]/[hparams]")
    if not isinstance(vals, list):
        raise SweepError(f"{file}: {where} {k} = {vals!r}: expected a list of values")
    if not vals:
        raise SweepError(f"{file}: {where} {k} = []: empty axis")
    norm = tuple(_value(file, where, field, v) for v in vals)
    if len(set(norm)) != len(norm):
        raise SweepError(f"{file}: {where} {k} = {vals!r}: repeated value")
    return field, norm


def _check_static(file: Path, where: str, axes: list, config: TrainConfig) -> None:
    """Every combination of the static axes is a valid TrainConfig (e.g. replay < num_envs)."""
    static = [(a, v) for a, v in axes if field_kind(a) == "config"]
    for values in itertools.product(*(v for _, v in static)):
        setting = dict(zip((a for a, _ in static), values, strict=True))
        try:
            dataclasses.replace(config, **setting)
        except ValueError as err:
            raise SweepError(f"{file}: {where}: {err} (at {setting})") from None


def _grids(file: Path, data: dict, fixed: dict, config: TrainConfig) -> tuple:
    """[grid] or the [[grid]] sub-grids, each a tuple of (axis, values)."""
    raw = data.get("grid")
    if raw is None:
        raise SweepError(f"{file}: no [grid] table (the axes to sweep)")
    raw_grids = raw if isinstance(raw, list) else [raw]
    grids = []
    for i, g in enumerate(raw_grids):
        where = "[grid]" if not isinstance(raw, list) else f"[[grid]] #{i + 1}"
        if not isinstance(g, dict):
            raise SweepError(f"{file}: {where} must be a table, got {g!r}")
        if not g:
            raise SweepError(f"{file}: {where} has no axes")
        axes = [_axis(file, where, k, vals, fixed) for k, vals in g.items()]
        grids.append(tuple(axes))
        _check_static(file, where, axes, config)
    return tuple(grids)


def _eval_value(file: Path, here: Path, k: str, v):
    """One validated [eval] value (a task file's path as a string relative to `here`)."""
    if k == "tasks":
        if isinstance(v, str):
            try:
                load_tasks(here / v)
            except ModarmError as err:
                raise SweepError(f"{file}: [eval] tasks = {v!r}: {err}") from None
            return str(here / v)
        if not isinstance(v, int) or isinstance(v, bool) or v < 1:
            raise SweepError(f"{file}: [eval] tasks = {v!r}: expected a count >= 1 or a path")
        return v
    if k in ("seed", "restarts", "final_rounds"):
        low = 0 if k == "seed" else 1
        if not isinstance(v, int) or isinstance(v, bool) or v < low:
            raise SweepError(f"{file}: [eval] {k} = {v!r}: expected an integer >= {low}")
        return v
    if k == "p_o":  # an obstacle probability per grid cell
        return check_number(f"{file}: [eval] p_o", v, 0.0, 1.0, SweepError)
    return check_number(f"{file}: [eval] {k}", v, 0.0, None, SweepError, lo_open=True)


def _eval_spec(file: Path, data: dict, here: Path) -> EvalSpec:
    ev = _table(file, data, "eval")
    _known(file, "[eval] ", ev, _EVAL_KEYS)
    return EvalSpec(**{k: _eval_value(file, here, k, v) for k, v in ev.items()})


def _heatmap(file: Path, data: dict, grids: tuple) -> tuple | None:
    """[plot] heatmap's two axes (default: the first two axes other than algo, if any)."""
    plot = _table(file, data, "plot")
    _known(file, "[plot] ", plot, _PLOT_KEYS)
    all_axes = list(dict.fromkeys(a for g in grids for a, _ in g))
    heatmap = plot.get("heatmap")
    if heatmap is None:
        rest = [a for a in all_axes if a != "algo"]
        return tuple(rest[:2]) if len(rest) >= 2 else None
    if not (isinstance(heatmap, list) and len(heatmap) == 2 and heatmap[0] != heatmap[1]):
        raise SweepError(f"{file}: [plot] heatmap = {heatmap!r}: expected two axis names")
    heatmap = tuple(str(h).removeprefix("env.") for h in heatmap)
    for h in heatmap:
        if h not in all_axes:
            raise SweepError(
                f"{file}: [plot] heatmap = {plot['heatmap']!r}: {h!r} is not a grid axis "
                f"({all_axes})"
            )
    return heatmap


def load_sweep(path: str | Path) -> Sweep:
    """Read and validate a grid file (TOML, stdlib tomllib). Every error is a SweepError naming
    the file, the field and the value, raised before anything is compiled. Format::

        name = "paper"          # results folder name (default: the file's stem)
        preset = "paper"        # base TrainConfig + HParams: paper | paper16 | tiny
        library = "../../library"  # module library folder, relative to this file (default: the
                                # bundled library; `modarm --library DIR` overrides both)
        seeds = 4               # n (seeds 0..n-1) or a list of seeds; PRNGKey(seed) as
                                # `modarm train --seed`
        block = 16              # most points per compiled call (what a Ctrl-C can lose)
        ik_restarts = 4         # IK starts of the reach test during training
        train_tasks = "t.json"  # optional task file to train on (default: random tasks)

        [config]                # TrainConfig fields for every point (static: set shapes)
        replay_capacity = 15000
        [hparams]               # HParams or EnvParams fields for every point (vmappable)
        gamma = 0.95
        [grid]                  # axes: field = [values]; every combination x every seed
        algo = ["dqn", "ddqn_per"]
        learning_rate = [1e-4, 2.5e-4]
        w_m = [0.05, 0.1]       # EnvParams fields by name (or "env.w_m")

        [eval]                  # held-out tasks the greedy designs are scored on
        tasks = 32              # count of random tasks, or a task file (relative to this file)
        seed = 1000             # their PRNG seed; p_o, eps_p [m], eps_n as sample_tasks
        restarts = 8            # IK starts when scoring
        final_rounds = 10       # rounds averaged for the final reward / training success
        [plot]
        heatmap = ["learning_rate", "w_m"]  # success over these two axes (x, y)

    Instead of one [grid], several [[grid]] tables give sub-grids whose points are united.
    Axes that are TrainConfig fields (algo, hidden, batch_size, num_envs, replay_capacity, ...)
    split the points into compile groups; HParams / EnvParams axes are vmapped. alpha, beta and
    priority_eps have no effect without prioritized replay: for dqn / ddqn they are reset to
    the base value, so the duplicates are trained once."""
    file = as_path("grid", path, SweepError)
    data = _read_grid_file(file)
    here = file.resolve().parent
    name, preset = _name_and_preset(file, data)
    config, hp = PRESETS[preset]
    seeds = _seeds(file, data)
    ints = _counts(file, data)
    paths = _paths(file, data, here)
    hp = _train_tasks_hparams(file, data, paths["train_tasks"], hp)
    fixed = _fixed_values(file, data)
    try:
        config, hp = apply_values(config, hp, fixed)
    except ValueError as e:
        raise SweepError(f"{file}: [config]: {e}") from None
    grids = _grids(file, data, fixed, config)
    return Sweep(
        path=file, name=name, preset=preset, library=paths["library"], seeds=tuple(seeds),
        block=ints["block"], ik_restarts=ints["ik_restarts"], train_tasks=paths["train_tasks"],
        config=config, hparams=hp, grids=grids, eval=_eval_spec(file, data, here),
        heatmap=_heatmap(file, data, grids),
    )  # fmt: skip
