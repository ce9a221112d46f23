"""What a design search returns: the best design with its per-task results (SearchResult),
the re-checked runners-up (Candidate), why tasks are missed (TaskFailure), and its text and
Markdown reports."""

from __future__ import annotations

import dataclasses

import numpy as np

from modarm_jax.host import format_table
from modarm_jax.objective import NMAX, REACH_REWARD, W_J, W_M

__all__ = ["Candidate", "TaskFailure", "SearchResult", "report_markdown"]


@dataclasses.dataclass(frozen=True)
class Candidate:
    """One evaluated design: names, score sum_i F (final evaluate), tasks reached, mass [kg],
    actuated joints, and the score the search-time scorer gave it."""

    names: tuple[str, ...]
    score: float
    num_reached: int
    mass: float
    num_joints: int
    search_score: float

    def to_json(self) -> dict:
        return {
            "modules": list(self.names),
            "score": self.score,
            "num_reached": self.num_reached,
            "mass": self.mass,
            "num_joints": self.num_joints,
            "search_score": self.search_score,
        }


@dataclasses.dataclass(frozen=True)
class TaskFailure:
    """Why task `task` is not reached. reason in {"out of reach", "blocked by obstacles",
    "orientation", "joint limits", "target inside an obstacle", "trade-off"}."""

    task: int
    reason: str
    detail: str


@dataclasses.dataclass(frozen=True)
class SearchResult:
    """Outcome of a search. Per-task arrays [T]: reached, pos_err [m], dir_err (1 - n.n_ee),
    within_limits, collision_free; q: per task the joint solution [N_J] [rad] (chain order =
    MJCF/URDF joint order) of the best design; target_pos, target_dir [T,3], eps_p [m], eps_n."""

    method: str
    design: tuple[str, ...]
    score: float
    mass: float
    num_joints: int
    reached: np.ndarray
    q: np.ndarray
    pos_err: np.ndarray
    dir_err: np.ndarray
    within_limits: np.ndarray
    collision_free: np.ndarray
    target_pos: np.ndarray
    target_dir: np.ndarray
    eps_p: np.ndarray
    eps_n: np.ndarray
    runners_up: tuple[Candidate, ...]
    failures: tuple[TaskFailure, ...]
    num_evaluated: int
    wall_time: float
    interrupted: bool = False
    budget: int = 0
    max_modules: int = NMAX
    seed: int | None = None
    notes: tuple[str, ...] = ()
    train_time: float = 0.0  # [s] ddqn: training the Q-network on the spot (not in wall_time)
    checkpoint: str | None = None  # ddqn: the run folder the Q-network came from
    constraints: str = "physical"  # "physical" or "paper" (see evaluate)
    self_collision_free: np.ndarray | None = None  # [T] (None: not checked, paper constraints)
    torque_ratio: np.ndarray | None = None  # [T] largest |static torque| / effort (None: idem)

    @property
    def feasible(self) -> bool:
        """True when the best design reaches every task."""
        return bool(np.all(self.reached))

    @property
    def num_modules(self) -> int:
        return len(self.design)

    def __str__(self) -> str:
        return _format_result(self)

    def to_json(self) -> dict:
        fail = {f.task: f for f in self.failures}
        return {
            "method": self.method,
            "design": list(self.design),
            "score": self.score,
            "feasible": self.feasible,
            "num_modules": self.num_modules,
            "num_joints": self.num_joints,
            "mass": self.mass,
            "num_evaluated": self.num_evaluated,
            "wall_time": self.wall_time,
            "train_time": self.train_time,
            "checkpoint": self.checkpoint,
            "interrupted": self.interrupted,
            "budget": self.budget,
            "max_modules": self.max_modules,
            "seed": self.seed,
            "constraints": self.constraints,
            "tasks": [
                {
                    "position": self.target_pos[t].tolist(),
                    "direction": self.target_dir[t].tolist(),
                    "eps_p": float(self.eps_p[t]),
                    "eps_n": float(self.eps_n[t]),
                    "reached": bool(self.reached[t]),
                    "q": np.asarray(self.q[t]).tolist(),
                    "pos_err": float(self.pos_err[t]),
                    "dir_err": float(self.dir_err[t]),
                    "within_limits": bool(self.within_limits[t]),
                    "collision_free": bool(self.collision_free[t]),
                    **physical_fields(self.self_collision_free, self.torque_ratio, t),
                    "failure": None
                    if t not in fail
                    else {"reason": fail[t].reason, "detail": fail[t].detail},
                }
                for t in range(len(self.reached))
            ],
            "runners_up": [c.to_json() for c in self.runners_up],
            "notes": list(self.notes),
        }


# ------------------------------------------------------------------------------ formatting


def physical_fields(self_free, torque_ratio, *idx) -> dict:
    """The JSON fields self_collision_free, torque_ok and torque_ratio of one result row
    (those measured: None arrays are left out)."""
    out: dict = {}
    if self_free is not None:
        out["self_collision_free"] = bool(self_free[idx])
    if torque_ratio is not None:
        r = float(torque_ratio[idx])
        out |= {"torque_ok": r <= 1.0, "torque_ratio": r}
    return out


def physical_cells(self_free, torque_ratio, *idx) -> tuple[str, str]:
    """The self-collision and torque/effort cells of a result row ("-": not checked)."""
    cell_self = "-" if self_free is None else ("free" if self_free[idx] else "HIT")
    cell_torque = "-" if torque_ratio is None else f"{float(torque_ratio[idx]):.2f}"
    return cell_self, cell_torque


def _task_rows(r: SearchResult) -> list[tuple]:
    fail = {f.task: f for f in r.failures}
    rows = [
        (
            "task",
            "target [m]",
            "direction",
            "reached",
            "pos err [mm]",
            "dir err",
            "self-coll.",
            "torque/effort",
            "q [deg]",
            "reason",
        )
    ]
    for t in range(len(r.reached)):
        rows.append(
            (
                str(t),
                "(" + ", ".join(f"{x:+.3f}" for x in r.target_pos[t]) + ")",
                "(" + ", ".join(f"{x:+.2f}" for x in r.target_dir[t]) + ")",
                "yes" if r.reached[t] else "NO",
                f"{1000 * r.pos_err[t]:.1f}",
                f"{r.dir_err[t]:.4f}",
                *physical_cells(r.self_collision_free, r.torque_ratio, t),
                " ".join(f"{x:+.0f}" for x in np.degrees(r.q[t])),
                f"{fail[t].reason}: {fail[t].detail}" if t in fail else "",
            )
        )
    return rows


def _runner_rows(r: SearchResult) -> list[tuple]:
    rows = [("rank", "score", "reached", "modules", "joints", "mass [kg]", "design")]
    everyone = [Candidate(r.design, r.score, int(r.reached.sum()), r.mass, r.num_joints, np.nan)]
    for i, c in enumerate(everyone + list(r.runners_up)):
        rows.append(
            (str(i + 1), f"{c.score:.3f}", f"{c.num_reached}/{len(r.reached)}", str(len(c.names)),
             str(c.num_joints), f"{c.mass:.3f}", " -> ".join(c.names))
        )  # fmt: skip
    return rows


def _summary(r: SearchResult) -> str:
    flag = " (INTERRUPTED: best so far)" if r.interrupted else ""
    return (
        f"method {r.method}: {r.num_evaluated} designs evaluated in {r.wall_time:.1f} s{flag}"
        + (f" (+ {r.train_time:.1f} s training the Q-network)" if r.train_time else "")
        + "\n"
        f"best design: {' -> '.join(r.design)}\n"
        f"modules {r.num_modules}, actuated joints {r.num_joints}, mass {r.mass:.3f} kg\n"
        f"score sum_i F(C,T_i) = {r.score:.3f}; reached {int(r.reached.sum())}/{len(r.reached)} "
        f"tasks; feasible: {'yes' if r.feasible else 'NO'}"
    )


def _format_result(r: SearchResult) -> str:
    parts = [_summary(r), format_table(_task_rows(r))]
    if r.runners_up:
        parts.append("top designs (final two-stage check):\n" + format_table(_runner_rows(r)))
    parts += list(r.notes)
    return "\n\n".join(parts)


def report_markdown(r: SearchResult, how: str = "") -> str:
    """A Markdown report: summary, per-task rows, runners-up and how the result was obtained."""
    fj = r.to_json()
    lines = [
        "# Design search report",
        "",
        "```",
        _summary(r),
        "```",
        "",
        "## Tasks",
        "",
        format_table(_task_rows(r), md=True),
        "",
        "## Top designs",
        "",
        format_table(_runner_rows(r), md=True),
        "",
        "## How it was obtained",
        "",
        f"- method `{r.method}`, budget {r.budget} designs, max_modules {r.max_modules}, "
        f"seed {fj['seed']}; {r.num_evaluated} distinct designs scored by the batched device "
        "IK (`reach_batch`), the best "
        f"{len(r.runners_up) + 1} re-checked by the two-stage `evaluate` (reported numbers).",
        f"- objective: max sum_i F(C, T_i), F = {REACH_REWARD:g} * reach - {W_J:g} * N_J - {W_M:g} * M [kg] "
        "(reach: position within eps_p, 1 - n.n_ee within eps_n, joint limits, no collision"
        + (
            "; no self-collision, static joint torques within the efforts)."
            if r.constraints == "physical"
            else "; the paper's acceptance)."
        ),
        "- q is in the joint order of `arm.urdf` / `arm.xml` (chain order).",
    ]
    lines += [f"- {n}" for n in r.notes]
    if how:
        lines.append(f"- {how}")
    return "\n".join(lines) + "\n"
