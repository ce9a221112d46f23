"""Points: stable ids (hashes of config, hyperparameters, seed and context) and sub-grids
united with the duplicates without effect trained once."""

from __future__ import annotations

import dataclasses

from modarm_jax.sweep import expand, load_sweep, point_id, unique_points


def test_point_ids_are_stable_hashes_of_config_hparams_seed_and_context(tiny_grid):
    sw = load_sweep(tiny_grid)
    a, b = expand(sw), expand(sw)
    assert [p.id for p in a] == [p.id for p in b]
    assert len({p.id for p in a}) == 4
    p = a[0]
    assert point_id(p.config, p.hparams, p.seed) == p.id
    assert point_id(dataclasses.replace(p.config, chunk_size=7), p.hparams, p.seed) == p.id
    assert point_id(p.config, p.hparams, p.seed + 1) != p.id
    assert point_id(p.config, p.hparams.replace(gamma=0.9), p.seed) != p.id
    assert point_id(dataclasses.replace(p.config, hidden=8), p.hparams, p.seed) != p.id
    assert point_id(p.config, p.hparams, p.seed, context="other library") != p.id


def test_sub_grids_are_united_and_duplicates_trained_once(write_grid):
    path = write_grid("""
preset = "tiny"
[[grid]]
algo = ["dqn"]
alpha = [0.4, 0.6]
[[grid]]
algo = ["ddqn_per", "dqn"]
alpha = [0.4, 0.6]
""")  # fmt: skip
    points = expand(load_sweep(path))
    assert len(points) == 6
    uniq = unique_points(points)
    assert sorted((p.config.algo, p.hparams.alpha) for p in uniq) == [
        ("ddqn_per", 0.4), ("ddqn_per", 0.6), ("dqn", 0.4)  # dqn: the preset's alpha
    ]  # fmt: skip
