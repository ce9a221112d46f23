"""The result of a workspace map: per-target arrays (Reachability), their summary statistics,
and z-slice maps of the reached share."""

from __future__ import annotations

import dataclasses

import numpy as np

from modarm_jax.errors import WorkspaceError
from modarm_jax.host import check_int, to_jsonable

__all__ = ["Reachability", "summarize", "slice_maps"]


@dataclasses.dataclass
class Reachability:
    """Per-target results of `workspace_map` (host numpy, N targets).

    position, direction [N,3] float32 (target [m], unit tool direction); eps_p [N] [m], eps_n
    [N] (1 - n.n_ee): tolerances; reached, within_limits, collision_free (no obstacle or floor
    contact), self_collision_free, inside_obstacle [N] bool; torque_ratio [N] (the largest
    |static torque| / effort over the joints: <= 1 is within the limits; self_collision_free
    True and torque_ratio 0 where the solver does not check them); pos_err [N] [m], dir_err [N]
    (1 - n.n_ee) of the best IK solution; q [N, N_J] float32
    [rad] (design's joints, chain order; None with keep_q=False); obstacles: the shared scene as
    boxes [K,2,3] [m] (None when there is none or the obstacles differ per target); region [2,3]
    [m]: the box the slices cover; info: settings, timings [s], device memory [bytes].
    """

    design: tuple[str, ...]
    position: np.ndarray
    direction: np.ndarray
    eps_p: np.ndarray
    eps_n: np.ndarray
    reached: np.ndarray
    within_limits: np.ndarray
    collision_free: np.ndarray
    self_collision_free: np.ndarray
    torque_ratio: np.ndarray
    inside_obstacle: np.ndarray
    pos_err: np.ndarray
    dir_err: np.ndarray
    q: np.ndarray | None
    obstacles: np.ndarray | None
    per_target_obstacles: bool
    region: np.ndarray
    info: dict

    def __len__(self) -> int:
        return int(self.reached.shape[0])

    def summary(self) -> dict:
        return summarize(self)

    def slices(self, heights: int = 4, bins: int = 20) -> dict:
        return slice_maps(self.position, self.reached, self.region, heights, bins)

    def to_json(self, heights: int = 4, bins: int = 20) -> dict:
        """JSON-serialisable summary, settings, timings and the slice maps (no per-target
        arrays)."""
        maps = self.slices(heights, bins)
        return {
            "design": list(self.design),
            "summary": self.summary(),
            "region": self.region.tolist(),
            "obstacles": None if self.obstacles is None else self.obstacles.tolist(),
            "per_target_obstacles": self.per_target_obstacles,
            "info": to_jsonable(self.info, nonfinite_as_none=True),
            "slices": to_jsonable(maps, nonfinite_as_none=True),
        }


def _stats(x: np.ndarray) -> dict:
    if x.size == 0:
        return {"mean": None, "median": None, "p95": None}
    x = np.asarray(x, np.float64)
    return {
        "mean": float(x.mean()),
        "median": float(np.median(x)),
        "p95": float(np.percentile(x, 95)),
    }


def summarize(r: Reachability) -> dict:
    """Reached share and count; statistics (mean, median, p95) of the final position error [m]
    and direction error (1 - n.n_ee) over all targets and over the reached ones; shares of all
    targets failing each criterion (not exclusive: a target may fail several)."""
    n = len(r)
    fail_p = r.pos_err > r.eps_p
    fail_n = r.dir_err > r.eps_n
    return {
        "targets": n,
        "reached": int(r.reached.sum()),
        "reached_share": float(r.reached.mean()),
        "pos_err_m": {"all": _stats(r.pos_err), "reached": _stats(r.pos_err[r.reached])},
        "dir_err": {"all": _stats(r.dir_err), "reached": _stats(r.dir_err[r.reached])},
        "failing_share": {
            "joint_limits": float((~r.within_limits).mean()),
            "collision": float((~r.collision_free).mean()),
            "self_collision": float((~r.self_collision_free).mean()),
            "joint_torque": float((r.torque_ratio > 1.0).mean()),
            "position": float(fail_p.mean()),
            "orientation": float(fail_n.mean()),
            "inside_obstacle": float(r.inside_obstacle.mean()),
        },
    }


def slice_maps(
    position: np.ndarray, reached: np.ndarray, region: np.ndarray, heights: int = 4, bins: int = 20
) -> dict:
    """Targets binned into `heights` z bands and bins x bins cells in x, y over region [2,3] [m]:
    counts total, reached [heights, bins, bins] (index [z, x, y]), share = reached / total (NaN
    where a cell has no target), and the x, y, z bin edges [m]."""
    heights = check_int("heights", heights, 1, error=WorkspaceError)
    bins = check_int("bins", bins, 1, error=WorkspaceError)
    lo, hi = np.asarray(region, np.float64)
    edges = [np.linspace(lo[i], hi[i], n + 1) for i, n in enumerate((bins, bins, heights))]
    pos = np.asarray(position, np.float64)
    total, _ = np.histogramdd(pos, bins=edges)
    hit, _ = np.histogramdd(pos[np.asarray(reached, bool)], bins=edges)
    total = np.moveaxis(total, 2, 0).astype(np.int64)
    hit = np.moveaxis(hit, 2, 0).astype(np.int64)
    with np.errstate(invalid="ignore", divide="ignore"):
        share = np.where(total > 0, hit / np.maximum(total, 1), np.nan)
    return {
        "x_edges": edges[0],
        "y_edges": edges[1],
        "z_edges": edges[2],
        "total": total,
        "reached": hit,
        "share": share,
    }
