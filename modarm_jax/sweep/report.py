"""The sweep report: metrics of every finished point, results / summary / curves tables (CSV
and Markdown), sweep.json, and with matplotlib (imported on use) reward curves and a success
heatmap."""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import io
import itertools
import json
import math
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import jax
import numpy as np

from modarm_jax.host import atomic_write, format_table
from modarm_jax.rl import dqn as dqn
from modarm_jax.sweep.grid import PER_ONLY, Sweep, field_kind
from modarm_jax.sweep.plan import compile_groups, group_label
from modarm_jax.sweep.points import Point, unique_points

__all__ = ["METRICS", "point_metrics", "write_report"]

METRICS = ("success", "final_reward", "train_success", "mass_kg", "modules", "joints", "wall_s")
_HEAD = {"success": "success (held-out)", "final_reward": "final reward",
         "train_success": "train success", "mass_kg": "mass [kg]", "modules": "modules",
         "joints": "joints", "wall_s": "wall/point [s]"}  # fmt: skip


def point_metrics(rec: dict, final_rounds: int) -> dict[str, float]:
    """final_reward / train_success (episodes of the last final_rounds rounds pooled), held-out
    success rate, mean mass [kg], modules and joints of the successful designs, wall_s (the
    point's share of its block's time, training and evaluation, compilation excluded)."""
    r, ev = rec["rounds"], rec["eval"]
    k = min(final_rounds, len(r["episodes"]))
    eps = sum(r["episodes"][-k:])
    ok = np.asarray(ev["success"], bool)
    nan = float("nan")
    return {
        "final_reward": sum(r["return_sum"][-k:]) / eps if eps else nan,
        "train_success": sum(r["successes"][-k:]) / eps if eps else nan,
        "success": float(ok.mean()),
        "mass_kg": float(np.mean(np.asarray(ev["mass"])[ok])) if ok.any() else nan,
        "modules": float(np.mean(np.asarray(ev["modules"])[ok])) if ok.any() else nan,
        "joints": float(np.mean(np.asarray(ev["joints"])[ok])) if ok.any() else nan,
        "wall_s": float(rec["timing"]["wall_s"]),
    }


def _fmt(x: float, digits: int = 3) -> str:
    return "nan" if x is None or not math.isfinite(x) else f"{x:.{digits}g}"


def _axis_value(p: Point, axis: str) -> Any:
    """The point's (canonical) value of an axis; None where it has no effect."""
    if axis in PER_ONLY and not dqn.algo_flags(p.config.algo)[1]:
        return None
    if field_kind(axis) == "config":
        return getattr(p.config, axis)
    if field_kind(axis) == "hp":
        return getattr(p.hparams, axis)
    return getattr(p.hparams.env, axis)


def _machine() -> dict:
    cpu = ""
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    dev = jax.devices()[0]
    return {"cpu": cpu, "cores": os.cpu_count(), "device": f"{dev.platform} {dev.device_kind}",
            "jax": jax.__version__}  # fmt: skip


def _write_csv(path: Path, head: list, rows: list) -> Path:
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(head)
    for r in rows:
        w.writerow(["" if v is None else (f"{v:.6g}" if isinstance(v, float) else v) for v in r])
    atomic_write(path, buf.getvalue().encode())
    return path


# ------------------------------------------------------------------------------- the tables


def _summary(uniq: list[Point], axes: list[str], met: dict) -> list[tuple]:
    """(combination, seeds, mean, std) per hyperparameter combination, best held-out success
    first (then best final reward)."""
    combos: dict[tuple, list[Point]] = {}
    for p in uniq:
        combos.setdefault((p.config.algo, *(_axis_value(p, a) for a in axes)), []).append(p)
    summary = []
    for key, ps in combos.items():
        vals = {m: np.array([met[p.id][m] for p in ps], float) for m in METRICS}
        mean = {m: float(np.nanmean(v)) if np.isfinite(v).any() else float("nan")
                for m, v in vals.items()}  # fmt: skip
        std = {m: float(np.nanstd(v)) if np.isfinite(v).sum() > 1 else float("nan")
               for m, v in vals.items()}  # fmt: skip
        summary.append((key, len(ps), mean, std))
    summary.sort(key=lambda s: (-np.nan_to_num(s[2]["success"], nan=-1),
                                -np.nan_to_num(s[2]["final_reward"], nan=-1e9)))  # fmt: skip
    return summary


def _results_md(sweep: Sweep, points, uniq, records, summary, axes, wall_s, backend) -> str:
    md_rows: list[list] = [["rank", "algo", *axes, "seeds", *(_HEAD[m] for m in METRICS)]]
    for i, (k, n, mu, sd) in enumerate(summary):
        cells = [
            _fmt(mu[m])
            + ("" if not math.isfinite(sd[m]) or m == "wall_s" else f" ± {_fmt(sd[m], 2)}")
            for m in METRICS
        ]
        md_rows.append([i + 1, *("-" if v is None else v for v in k), n, *cells])
    n_total = len(unique_points(points))
    tasks_desc = (
        f"the tasks of {sweep.eval.tasks}" if isinstance(sweep.eval.tasks, str) else
        f"{sweep.eval.tasks} random tasks (seed {sweep.eval.seed}, p_o {sweep.eval.p_o}, "
        f"eps_p {sweep.eval.eps_p} m, eps_n {sweep.eval.eps_n})"
    )  # fmt: skip
    c, fr = sweep.config, sweep.eval.final_rounds
    lines = [
        f"# Sweep `{sweep.name}`",
        "",
        f"Grid `{sweep.path}`; preset `{sweep.preset}` ({c.num_envs} env(s) x "
        f"{c.num_iterations} iterations, replay {c.replay_capacity}); {len(uniq)} of {n_total} "
        f"points finished; seeds {list(sweep.seeds)}. Held-out success: the greedy design on "
        f"each of {tasks_desc}, scored with the batched IK ({sweep.eval.restarts} starts); mass, "
        "modules and joints: means over the successful designs. Final reward / train success: "
        f"training episodes of the last {fr} rounds. Mean ± std over seeds; '-': no effect "
        "(alpha / beta without PER).",
        "",
        format_table(md_rows, md=True),
        "",
    ]
    compile_s = {}
    for p in uniq:  # one compile per block that compiled (first block of a group per process)
        t = records[p.id]["timing"]
        compile_s[(t.get("host"), t["block_wall_s"])] = t["compile_s"]
    lines.append(
        f"wall/point: training + evaluation time per point, compilation excluded (compilation: "
        f"{sum(compile_s.values()):.0f} s in all)."
        + ("" if wall_s is None else f" Wall time of the last run: {wall_s:.0f} s ({backend}).")
    )
    return "\n".join(lines) + "\n"


def _curve_rows(uniq: list[Point], records: dict) -> list[list]:
    """Per-round training reward, success and loss of every point."""
    curve_rows = []
    for p in uniq:
        r = records[p.id]["rounds"]
        for i, e in enumerate(r["episodes"]):
            reward = r["return_sum"][i] / e if e else float("nan")
            success = r["successes"][i] / e if e else float("nan")
            curve_rows.append([p.id, i + 1, reward, success, r["loss"][i]])
    return curve_rows


def _sweep_meta(sweep: Sweep, points, uniq, wall_s, backend) -> dict:
    groups = compile_groups(points)
    return {
        "name": sweep.name, "grid": str(sweep.path), "preset": sweep.preset,
        "points": len(unique_points(points)), "finished": len(uniq), "seeds": list(sweep.seeds),
        "groups": {group_label(cfg, sweep.config): len(ps) for cfg, ps in groups.items()},
        "eval": dataclasses.asdict(sweep.eval), "heatmap": sweep.heatmap,
        "wall_s_last_run": wall_s, "backend": backend, "machine": _machine(),
    }  # fmt: skip


def write_report(
    sweep: Sweep, points: Sequence[Point], records: dict[str, dict], out: Path,
    wall_s: float | None = None, backend: str = "local",
) -> list[Path]:  # fmt: skip
    """results.csv (one row per finished point), summary.csv and results.md (mean / std over
    seeds per hyperparameter combination, best held-out success first), curves.csv (per-round
    training reward of every point), sweep.json, and with matplotlib reward_curves.png and
    heatmap.png (success over [plot] heatmap, one panel per algorithm / static group)."""
    out.mkdir(parents=True, exist_ok=True)
    uniq = [p for p in unique_points(points) if p.id in records]
    axes = [a for a in sweep.axes if a != "algo"]
    met = {p.id: point_metrics(records[p.id], sweep.eval.final_rounds) for p in uniq}
    files = []
    head = ["id", "algo", *axes, "seed", *METRICS]
    rows = [[p.id, p.config.algo, *(_axis_value(p, a) for a in axes), p.seed,
             *(met[p.id][m] for m in METRICS)] for p in uniq]  # fmt: skip
    files.append(_write_csv(out / "results.csv", head, rows))
    summary = _summary(uniq, axes, met)
    files.append(_write_csv(
        out / "summary.csv",
        ["algo", *axes, "seeds", *(f"{m}_{s}" for m in METRICS for s in ("mean", "std"))],
        [[*k, n, *(x for m in METRICS for x in (mu[m], sd[m]))] for k, n, mu, sd in summary],
    ))  # fmt: skip
    files.append(out / "results.md")
    md = _results_md(sweep, points, uniq, records, summary, axes, wall_s, backend)
    atomic_write(files[-1], md.encode())
    head = ["id", "round", "reward", "success", "loss"]
    files.append(_write_csv(out / "curves.csv", head, _curve_rows(uniq, records)))
    meta = _sweep_meta(sweep, points, uniq, wall_s, backend)
    files.append(out / "sweep.json")
    atomic_write(files[-1], (json.dumps(meta, indent=2) + "\n").encode())
    try:
        files += _plots(sweep, points, records, met, out)
    except ImportError:
        print("modarm: matplotlib not installed, no plots (pip install 'modarm_jax[plot]')",
              file=sys.stderr)  # fmt: skip
    return files


# -------------------------------------------------------------------------------- the plots


@dataclasses.dataclass(frozen=True)
class _Panels:
    """One plot panel per combination of the static axes outside the heatmap; the curves of
    one panel coloured by the point's vmapped axes."""

    sweep: Sweep
    statics: list[str]

    def of(self, p: Point) -> str:
        return " ".join(f"{getattr(p.config, a)}" if a == "algo" else f"{a}={getattr(p.config, a)}"
                        for a in self.statics) or self.sweep.name  # fmt: skip

    def combo(self, p: Point) -> tuple:  # the point's vmapped axes
        return tuple((a, _axis_value(p, a)) for a in self.sweep.axes if field_kind(a) != "config")


def _plots(sweep, points, records, met, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    uniq = [p for p in unique_points(points) if p.id in records]
    if not uniq:
        return []
    heat = sweep.heatmap or ()
    pan = _Panels(sweep, [a for a in sweep.axes if field_kind(a) == "config" and a not in heat])
    panels = list(dict.fromkeys(pan.of(p) for p in uniq))
    files = [_reward_curves(plt, sweep, uniq, records, pan, panels, out)]
    if heat:
        files.append(_heatmap(plt, points, met, pan, panels, heat, out))
    return files


def _reward_curves(plt, sweep, uniq, records, pan: _Panels, panels, out: Path) -> Path:
    fig, axs = plt.subplots(1, len(panels), figsize=(5 * len(panels), 3.6), squeeze=False)
    combo_keys = list(dict.fromkeys(pan.combo(p) for p in uniq))
    cmap = plt.get_cmap("tab20" if len(combo_keys) > 10 else "tab10")
    for ax, panel in zip(axs[0], panels, strict=True):
        labelled = set()
        for p in uniq:
            if pan.of(p) != panel:
                continue
            r = records[p.id]["rounds"]
            e = np.asarray(r["episodes"], float)
            y = np.where(e > 0, np.asarray(r["return_sum"]) / np.maximum(e, 1), np.nan)
            ck = pan.combo(p)
            j = combo_keys.index(ck)
            label = ", ".join(f"{a}={v}" for a, v in ck if v is not None) or None
            show = label if (label not in labelled and len(combo_keys) <= 12) else None
            labelled.add(label)
            ax.plot(np.arange(1, len(y) + 1), y, color=cmap(j % cmap.N), lw=0.9, alpha=0.7,
                    label=show)  # fmt: skip
        ax.set_title(panel)
        ax.set_xlabel(f"round ({sweep.config.actions_per_round} iterations)")
        ax.set_ylabel("average episode reward")
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=6)
    fig.tight_layout()
    path = out / "reward_curves.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _heatmap(plt, points, met, pan: _Panels, panels, heat, out: Path) -> Path:
    xa, ya = heat
    xs = sorted({v for p in points for a, v in p.coords if a == xa}, key=_sort_key)
    ys = sorted({v for p in points for a, v in p.coords if a == ya}, key=_sort_key)
    size = (len(panels) * (1.4 + 0.9 * len(xs)) + 1.0, 1.4 + 0.6 * len(ys))
    fig, axs = plt.subplots(1, len(panels), figsize=size, squeeze=False, layout="constrained")
    for ax, panel in zip(axs[0], panels, strict=True):
        cells: dict[tuple, list[float]] = {}
        for p in points:  # every grid coordinate, duplicates included
            c = dict(p.coords)
            if p.id in met and pan.of(p) == panel and xa in c and ya in c:
                cells.setdefault((c[xa], c[ya]), []).append(met[p.id]["success"])
        grid = np.full((len(ys), len(xs)), np.nan)
        for (x, y), v in cells.items():
            grid[ys.index(y), xs.index(x)] = np.mean(v)
        im = ax.imshow(grid, vmin=0, vmax=1, cmap="viridis", origin="lower", aspect="auto")
        for i, j in itertools.product(range(len(ys)), range(len(xs))):
            if np.isfinite(grid[i, j]):
                ax.text(j, i, f"{grid[i, j]:.2f}", ha="center", va="center", fontsize=7,
                        color="white" if grid[i, j] < 0.5 else "black")  # fmt: skip
        ax.set_xticks(range(len(xs)), [str(v) for v in xs], fontsize=7)
        ax.set_yticks(range(len(ys)), [str(v) for v in ys], fontsize=7)
        ax.set_xlabel(xa)
        ax.set_ylabel(ya)
        ax.set_title(f"{panel}: held-out success", fontsize=9)
    fig.colorbar(im, ax=axs[0].tolist(), fraction=0.04, label="success")
    path = out / "heatmap.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _sort_key(v):
    return (0, v, "") if isinstance(v, int | float) else (1, 0, str(v))
