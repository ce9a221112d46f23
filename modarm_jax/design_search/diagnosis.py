"""Why a search's best design misses a task: the target lies in an obstacle, other searched
designs reach it (a trade-off), or, from exact checks of the top designs without the obstacles
and without the tool direction, blocked by obstacles, self-collision, joint torque, orientation,
joint limits or out of reach."""

from __future__ import annotations

import jax
import numpy as np

from modarm_jax import program_cache
from modarm_jax.design_search.result import TaskFailure
from modarm_jax.design_search.scorer import Scorer
from modarm_jax.host import tree_take
from modarm_jax.ik import IKConfig, IKParams
from modarm_jax.library import Library
from modarm_jax.reach import Evaluation, evaluate
from modarm_jax.tasks import Tasks, inside_boxes

__all__: list[str] = []


def diagnose(
    library: Library,
    cands: list[tuple[str, ...]],
    tasks: Tasks,
    failed: list[int],
    sc: Scorer,
    key: jax.Array,
    cfg: IKConfig,
    w_j: float,
    w_m: float,
    lanes: int,
) -> list[TaskFailure]:
    """A TaskFailure for each failed task (by task), from the scorer's cache and exact checks
    of the designs `cands` (in batches of `lanes`: driver.check_lanes)."""
    out, rest = _from_search(tasks, failed, sc)
    if rest:
        out.update(_from_exact_checks(library, cands, tasks, rest, sc, key, cfg, w_j, w_m, lanes))
    return [out[t] for t in sorted(out)]


def _from_search(
    tasks: Tasks, failed: list[int], sc: Scorer
) -> tuple[dict[int, TaskFailure], list[int]]:
    """Failures explained by the tasks and the searched designs alone (target inside an
    obstacle, trade-off), and the failed tasks left."""
    out: dict[int, TaskFailure] = {}
    inside = inside_boxes(tasks.position, tasks.box_lo, tasks.box_hi, tasks.box_mask)
    rest = []
    for t in failed:
        others = [d for d, e in sc.cache.items() if e.reached[t]]
        if inside[t]:
            out[t] = TaskFailure(
                t, "target inside an obstacle", "the target point lies in an obstacle box"
            )
        elif others:
            best = max(others, key=lambda d: sc.cache[d].total)
            out[t] = TaskFailure(
                t, "trade-off",
                f"reached by {len(others)} searched design(s) (e.g. {' -> '.join(best)}) that miss "
                "other tasks; no searched design reaches them all",
            )  # fmt: skip
        else:
            rest.append(t)
    return out, rest


def _from_exact_checks(
    library: Library,
    cands: list[tuple[str, ...]],
    tasks: Tasks,
    rest: list[int],
    sc: Scorer,
    key: jax.Array,
    cfg: IKConfig,
    w_j: float,
    w_m: float,
    lanes: int,
) -> dict[int, TaskFailure]:
    """Failures of the tasks `rest` from two exact checks of `cands` (batches of `lanes`):
    without the obstacles, and without the obstacles and the tool direction."""
    eps_p, eps_n = np.asarray(tasks.eps_p), np.asarray(tasks.eps_n)
    sub = tree_take(tasks, np.asarray(rest))
    free = sub.replace(box_mask=np.zeros_like(np.asarray(sub.box_mask)))
    k1, k2 = program_cache.split(key)
    e_free = evaluate(
        library, cands, free, key=k1, ik_config=cfg, w_j=w_j, w_m=w_m, chunk=lanes,
        fixed_shapes=True,
    )  # fmt: skip
    e_pos = evaluate(
        library, cands, free.replace(eps_n=np.full(len(rest), 2.0)), key=k2, ik_config=cfg,
        ik_params=IKParams(dir_weight=0.0), w_j=w_j, w_m=w_m, chunk=lanes, fixed_shapes=True,
    )  # fmt: skip
    out = {}
    for j, t in enumerate(rest):
        closest = min(
            float(e_pos.pos_err[:, j].min()),
            float(min(e.pos_err[t] for e in sc.cache.values())) if sc.cache else np.inf,
        )
        out[t] = _classify(t, j, cands, e_free, e_pos, eps_p[t], eps_n[t], closest)
    return out


def _classify(
    t: int,
    j: int,
    cands: list[tuple[str, ...]],
    e_free: Evaluation,
    e_pos: Evaluation,
    eps_p: np.floating,
    eps_n: np.floating,
    closest: float,
) -> TaskFailure:
    """The failure of task t (column j of the exact checks) with its tolerances (numpy
    scalars, compared at their own precision); closest: the closest approach of any design [m]."""
    pe_ok = e_free.pos_err[:, j] <= eps_p
    de_ok = e_free.dir_err[:, j] <= eps_n
    if e_free.reached[:, j].any():
        d = cands[int(np.argmax(e_free.reached[:, j]))]
        return TaskFailure(
            t, "blocked by obstacles",
            f"{' -> '.join(d)} reaches it without the obstacles, no design with them",
        )  # fmt: skip
    met = pe_ok & de_ok & e_free.within_limits[:, j] & e_free.collision_free[:, j]
    if e_free.self_collision_free is not None and (met & ~e_free.self_collision_free[:, j]).any():
        return TaskFailure(
            t, "self-collision", "pose met within the joint limits only with the arm hitting itself"
        )  # fmt: skip
    if e_free.torque_ratio is not None and (met & (e_free.torque_ratio[:, j] > 1.0)).any():
        ratio = float(e_free.torque_ratio[met, j].min())
        return TaskFailure(
            t, "joint torque",
            f"pose met, but a joint needs {ratio:.2f}x its effort limit to hold the arm"
            " and the payload",
        )  # fmt: skip
    if (pe_ok & de_ok & ~e_free.within_limits[:, j]).any():
        return TaskFailure(t, "joint limits", "pose met only outside the joint limits")
    if e_pos.reached[:, j].any():
        best_dir = float(e_free.dir_err[pe_ok, j].min()) if pe_ok.any() else float("nan")
        return TaskFailure(
            t, "orientation",
            f"position within eps_p, but no tool direction within eps_n={eps_n:g} "
            f"(best 1 - n.n_ee {best_dir:.3f} at the position)",
        )  # fmt: skip
    if (e_pos.pos_err[:, j] <= eps_p).any():
        return TaskFailure(t, "joint limits", "position met only outside the joint limits")
    return TaskFailure(
        t, "out of reach",
        f"closest approach {closest:.3f} m > eps_p {eps_p:g} m, even without "
        "obstacles and tool direction",
    )  # fmt: skip
