"""Workspace map reports: z-slice heat maps of the reached share (PNG), summary.json, and the
readable tables `modarm evaluate` prints."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from modarm_jax.errors import WorkspaceError
from modarm_jax.host import format_table, to_jsonable
from modarm_jax.reach.workspace_result import Reachability

__all__ = ["plot_slices", "write_report", "format_summary"]


def slice_boxes(boxes: np.ndarray | None, z0: float, z1: float) -> list[tuple]:
    """(x0, y0, x1, y1) of the boxes that overlap the band z0 <= z < z1 with positive height."""
    if boxes is None:
        return []
    out = []
    for lo, hi in np.asarray(boxes).reshape(-1, 2, 3):
        if lo[2] < z1 and hi[2] > z0:
            out.append((float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])))
    return out


def _share_cmap():
    """Red (0) over yellow to green (1); grey where a cell has no target (NaN)."""
    from matplotlib.colors import ListedColormap

    cmap = ListedColormap(
        np.vstack([np.linspace([0.75, 0.1, 0.1, 1], [0.95, 0.85, 0.2, 1], 128),
                   np.linspace([0.95, 0.85, 0.2, 1], [0.1, 0.6, 0.25, 1], 128)])
    )  # fmt: skip
    return cmap.with_extremes(bad=(0.88, 0.88, 0.88, 1.0))


def _draw_band(ax, maps: dict, k: int, obstacles, cmap):
    """Panel of z band k: the share heat map, the obstacle squares, the base; -> the image."""
    from matplotlib.patches import Rectangle
    from matplotlib.ticker import MaxNLocator

    xe, ye, ze = (np.asarray(maps[e]) for e in ("x_edges", "y_edges", "z_edges"))
    share, total = np.asarray(maps["share"], np.float64), np.asarray(maps["total"])
    im = ax.imshow(
        share[k].T, origin="lower", extent=(xe[0], xe[-1], ye[0], ye[-1]), vmin=0.0,
        vmax=1.0, cmap=cmap, interpolation="nearest", aspect="equal",
    )  # fmt: skip
    for x0, y0, x1, y1 in slice_boxes(obstacles, ze[k], ze[k + 1]):
        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, hatch="///",
                               edgecolor="black", lw=1.0))  # fmt: skip
    ax.plot([0], [0], marker="+", color="black", ms=8, mew=1.5)
    ax.set_xlim(xe[0], xe[-1])
    ax.set_ylim(ye[0], ye[-1])
    cnt = int(total[k].sum())
    hit = int(np.nansum(share[k] * total[k]))
    pct = f"{100 * hit / cnt:.1f} %" if cnt else "-"
    ax.set_title(f"z {ze[k]:.2f}..{ze[k + 1]:.2f} m: {pct} of {cnt}", fontsize=9)
    ax.set_xlabel("x [m]", fontsize=8)
    ax.set_ylabel("y [m]", fontsize=8)
    ax.xaxis.set_major_locator(MaxNLocator(5))
    ax.yaxis.set_major_locator(MaxNLocator(5))
    ax.tick_params(labelsize=7)
    return im


def plot_slices(
    maps: dict,
    path: str | Path,
    obstacles: np.ndarray | None = None,
    title: str = "",
    panels: Sequence[int] | None = None,
) -> Path:
    """Heat maps of the reached share in x, y, one panel per z band of `maps` (slice_maps; or
    the bands listed in `panels`), obstacles that intersect a band drawn as hatched squares, the
    base as a cross; saved as PNG with matplotlib (Agg). Raises ImportError without matplotlib."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    ze = np.asarray(maps["z_edges"])
    idx = list(range(len(ze) - 1)) if panels is None else list(panels)
    n = len(idx)
    cols = min(n, 4)
    rows = -(-n // cols)
    fig = Figure(figsize=(3.3 * cols + 0.8, 3.3 * rows + 0.5), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    cmap = _share_cmap()
    axes = fig.subplots(rows, cols, squeeze=False)
    im = None
    for a, k in enumerate(idx):
        im = _draw_band(axes[a // cols][a % cols], maps, k, obstacles, cmap)
    for a in range(n, rows * cols):
        axes[a // cols][a % cols].set_axis_off()
    if im is not None:
        cb = fig.colorbar(im, ax=axes.ravel().tolist(), shrink=0.85)
        cb.set_label("reached share (grey: no target)", fontsize=8)
    if title:
        fig.suptitle(title, fontsize=9)
    path = Path(path)
    fig.savefig(path)
    return path


def write_report(r: Reachability, out: str | Path, heights: int = 4, bins: int = 20,
                 extra: dict | None = None) -> tuple[list[Path], str]:  # fmt: skip
    """Write summary.json (Reachability.to_json plus `extra`) and the slice pictures
    slices.png (all heights) and slice_<k>.png (one per height) to the folder `out`.
    Returns (paths written, note: why the pictures are missing, empty when they are not)."""
    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise WorkspaceError(f"out: {out}: cannot create the folder ({e})") from None
    doc = r.to_json(heights, bins)
    if extra:
        doc = {**to_jsonable(extra, nonfinite_as_none=True), **doc}
    paths = [out / "summary.json"]
    paths[0].write_text(json.dumps(doc, indent=1) + "\n")
    maps = r.slices(heights, bins)
    name = " - ".join(r.design)
    if len(name) > 100:
        name = name[:97] + "..."
    s = r.summary()
    title = f"{name}\nreached {100 * s['reached_share']:.1f} % of {len(r)} targets"
    if r.per_target_obstacles:
        title += " (obstacles differ per target: not drawn)"
    try:
        paths.append(plot_slices(maps, out / "slices.png", r.obstacles, title))
        for k in range(heights):
            paths.append(plot_slices(maps, out / f"slice_{k}.png", r.obstacles, title, [k]))
    except ImportError as e:
        return paths, f"no pictures: matplotlib is missing ({e}); pip install matplotlib"
    return paths, ""


def _pct(x) -> str:
    return f"{100 * x:.1f} %"


def _err_row(label, st, scale, fmt) -> tuple:
    a, h = st["all"], st["reached"]
    cells = [label]
    for part in (a, h):
        cells += [("-" if part[k] is None else fmt.format(scale * part[k]))
                  for k in ("mean", "median", "p95")]  # fmt: skip
    return tuple(cells)


def _band_rows(r: Reachability, heights: int) -> list[tuple]:
    """Targets and reached share per z band."""
    maps = r.slices(heights, 1)
    z = maps["z_edges"]
    bands = [("height z [m]", "targets", "reached share")]
    for k in range(len(z) - 1):
        t = int(maps["total"][k].sum())
        h = int(maps["reached"][k].sum())
        bands.append((f"{z[k]:.2f}..{z[k + 1]:.2f}", str(t), _pct(h / t) if t else "-"))
    return bands


def _run_line(i: dict) -> str:
    """Devices, chunk, IK settings, timings and device memory of a run (Reachability.info)."""
    tps = i["targets_per_s"]
    run = (
        f"{i['num_devices']} device(s) ({', '.join(sorted(set(i['devices'])))}), chunk "
        f"{i['chunk_stage1']} ({i['restarts']} restarts x {i['iterations']} iterations"
        + (f"; stage 2: {i['stage2_targets']} targets, {i['stage2_restarts']} x "
           f"{i['stage2_iterations']}" if i["stage2_targets"] else "")
        + f"); compile {i['compile_s']:.1f} s, IK {i['run_s']:.1f} s"
        + (f" = {tps:,.0f} targets/s" if tps else "")
    )  # fmt: skip
    mem = i["device_bytes_per_chunk"]
    if mem:
        run += f"; device memory per chunk ~{mem / 2**20:.1f} MiB"
    return run


def format_summary(r: Reachability, heights: int = 4) -> str:
    """Readable tables: reached share, errors, failure shares, reached share per height, and
    how the run went (devices, chunk, timings)."""
    s = r.summary()
    n = s["targets"]
    head = f"design: {' -> '.join(r.design)}\n"
    top = [
        ("targets", "reached", "share"),
        (str(n), str(s["reached"]), _pct(s["reached_share"])),
    ]
    errs = [
        ("final error", "mean", "median", "p95", "mean (reached)", "median", "p95"),
        _err_row("position [mm]", s["pos_err_m"], 1000.0, "{:.1f}"),
        _err_row("direction (1 - n.n_ee)", s["dir_err"], 1.0, "{:.4f}"),
    ]
    f = s["failing_share"]
    fails = [
        ("failing (not exclusive)", "share of targets"),
        ("position > eps_p", _pct(f["position"])),
        ("direction > eps_n", _pct(f["orientation"])),
        ("joint limits", _pct(f["joint_limits"])),
        ("collision (obstacles, floor)", _pct(f["collision"])),
        ("self-collision", _pct(f["self_collision"])),
        ("joint torque > effort", _pct(f["joint_torque"])),
        ("target inside an obstacle", _pct(f["inside_obstacle"])),
    ]
    return "\n\n".join(
        [
            head + format_table(top),
            format_table(errs),
            format_table(fails),
            format_table(_band_rows(r, heights)),
            _run_line(r.info),
        ]
    )
