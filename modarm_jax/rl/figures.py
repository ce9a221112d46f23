"""The paper's training figures (Figures 14-16: loss, max Q, average reward per round) from the
metrics.csv of one or more run directories. matplotlib is imported on first use."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

__all__ = ["plot_training"]

FIGURES = {"loss": 14, "max_q": 15, "reward": 16}  # the paper's figure numbers


def _read_csv(path: Path) -> dict[str, np.ndarray]:
    rows = list(csv.reader(path.read_text().splitlines()))
    head, data = rows[0], np.array([[float(x) for x in r] for r in rows[1:] if r])
    return {h: data[:, i] for i, h in enumerate(head)}


def plot_training(
    runs: dict[str, str | Path], out_dir: str | Path, round_len: int = 150
) -> list[Path]:
    """The paper's Figures 14-16 for several runs side by side: loss, max Q and average reward
    per round of `round_len` environment steps (the paper's round). runs: label -> run
    directory. Writes loss.png, max_q.png and reward.png into out_dir; returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    data = {}
    for label, d in runs.items():
        m = _read_csv(Path(d) / "metrics.csv")
        cfg = json.loads((Path(d) / "config.json").read_text())["config"]
        m["env_steps"] = m["step"] * cfg["num_envs"]
        data[label] = m
    paths = []
    for name, ylabel in (
        ("loss", "loss"),
        ("max_q", "max Q"),
        ("reward", "average reward per round"),
    ):
        fig, ax = plt.subplots(figsize=(6, 3.6))
        for label, m in data.items():
            if name == "reward":
                r = np.floor((m["env_steps"] - 1) / round_len).astype(int)
                n = r.max() + 1
                ret = np.bincount(r, weights=m["return_sum"], minlength=n)
                eps = np.bincount(r, weights=m["episodes"], minlength=n)
                avg = np.where(eps > 0, ret / np.maximum(eps, 1), np.nan)
                ax.plot(np.arange(1, n + 1), avg, label=label)
                ax.set_xlabel(f"round ({round_len} environment steps)")
            else:
                x, y = m["env_steps"], m[name]
                if name == "loss":  # only the iterations with a gradient step
                    keep = y != 0
                    x, y = x[keep], y[keep]
                k = max(1, len(y) // 200)  # moving average over ~0.5% of the run
                if len(y) >= k and len(y):
                    ax.plot(x[k - 1 :], np.convolve(y, np.ones(k) / k, mode="valid"), label=label)
                ax.set_xlabel("environment steps")
        ax.set_ylabel(ylabel)
        ax.set_title(f"Fig. {FIGURES[name]}: {ylabel}")
        ax.grid(alpha=0.3)
        ax.legend()
        fig.tight_layout()
        p = out_dir / f"{name}.png"
        fig.savefig(p, dpi=120)
        plt.close(fig)
        paths.append(p)
    return paths
