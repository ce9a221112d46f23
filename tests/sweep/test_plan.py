"""The plan: compile groups (one static config each, hyperparameters varying inside) and
blocks of equal size, the short last block padded with its last point."""

from __future__ import annotations

from helpers import ROOT

from modarm_jax.sweep import (
    block_size,
    compile_groups,
    expand,
    load_sweep,
    make_blocks,
    unique_points,
)

PAPER = ROOT / "experiments/sweeps/paper.toml"


def test_paper_grid_expands_to_two_compile_groups():
    sw = load_sweep(PAPER)
    assert (
        sw.name == "paper" and sw.seeds == (0, 1, 2, 3) and sw.heatmap == ("learning_rate", "w_m")
    )
    assert sw.config.replay_capacity >= sw.config.num_iterations * sw.config.num_envs
    points = expand(sw)
    assert len(points) == 2 * 3 * 2 * 2 * 2 * 4
    groups = compile_groups(points)
    assert sorted(c.algo for c in groups) == ["ddqn_per", "dqn"]
    by_algo = {c.algo: ps for c, ps in groups.items()}
    assert len(by_algo["ddqn_per"]) == 96  # every alpha x beta x lr x w_m x seed
    assert len(by_algo["dqn"]) == 24  # alpha / beta have no effect without PER: trained once
    for c, ps in groups.items():  # one static config per group, hparams vary inside
        assert all(p.config == c for p in ps)
        assert len({(p.hparams.learning_rate, p.hparams.env.w_m) for p in ps}) == 6
    assert len(unique_points(points)) == 120


def test_static_axes_split_compile_groups(write_grid):
    path = write_grid("""
preset = "tiny"
seeds = [3, 5]
[hparams]
gamma = 0.9
[grid]
hidden = [16, 32]
learning_rate = [1e-3, 1e-4, 3e-4]
"env.w_j" = [0.2]
""")  # fmt: skip
    sw = load_sweep(path)
    points = expand(sw)
    assert len(points) == 2 * 3 * 2
    groups = compile_groups(points)
    assert sorted(c.hidden for c in groups) == [16, 32]
    for ps in groups.values():
        assert len(ps) == 6 and {p.seed for p in ps} == {3, 5}
        assert {p.hparams.learning_rate for p in ps} == {1e-3, 1e-4, 3e-4}
        assert all(p.hparams.gamma == 0.9 and p.hparams.env.w_j == 0.2 for p in ps)
    assert sw.heatmap == ("hidden", "learning_rate")  # default: the first two axes


def test_blocks_pad_the_short_last_block_with_its_last_point():
    points = expand(load_sweep(PAPER))[:5]
    blocks = make_blocks(points, 2)
    assert [n for _, n in blocks] == [2, 2, 1]
    assert all(len(b) == 2 for b, _ in blocks)
    assert blocks[-1][0] == [points[4], points[4]]
    assert [block_size(n, 16) for n in (1, 5, 16, 17, 24, 96)] == [1, 5, 16, 9, 12, 16]
    assert block_size(4, 3) == 2  # tiny.toml: 2 blocks of 2
