"""Every public function's arguments beyond the basic cases: a wrong type, NaN / inf, a
negative, empty or out-of-range value is a ModarmError naming the argument and the value,
raised on the host before anything compiles (no raw TypeError, no NaN score, no silent
acceptance)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers import KNOWN

import modarm_jax as M
from modarm_jax.design_search import GAConfig, count_designs
from modarm_jax.reach import workspace_map
from modarm_jax.rl import (
    EnvParams,
    HParams,
    TrainConfig,
    make_train,
    preset,
    run_training,
    train_design,
)
from modarm_jax.tasks import check_payloads, make_tasks, sample_tasks

NAN, INF = math.nan, math.inf


def _tasks():
    return make_tasks([[0.3, 0.0, 0.5]], [[0.0, 0.0, 1.0]])


def _ev(**kw):
    return lambda lib: M.evaluate(lib, KNOWN, _tasks(), **kw)


def _search(**kw):
    kw = {"method": "random", "budget": 8, "progress": False, **kw}
    return lambda lib: M.search(_tasks(), lib, **kw)


def _map(targets=16, **kw):
    return lambda lib: workspace_map(lib, KNOWN, targets, 0, progress=False, **kw)


def _train(tmp, **kw):
    cfg, hp = preset("tiny")
    kw = {"config": cfg, "hparams": hp, "progress": False, **kw}
    return lambda lib: train_design(tmp, lib, **kw)


# (call on the tiny library, text the message must hold: the argument and the value)
CASES = {
    # evaluate
    "evaluate w_j nan": (_ev(w_j=NAN), "w_j: must be a finite number >= 0.0, got nan"),
    "evaluate w_m text": (_ev(w_m="x"), "w_m: must be a finite number >= 0.0, got 'x'"),
    "evaluate w_j negative": (_ev(w_j=-1.0), "w_j: must be a finite number >= 0.0, got -1.0"),
    "evaluate w_m list": (_ev(w_m=[1]), "w_m: must be a finite number >= 0.0, got [1]"),
    "evaluate chunk zero": (_ev(chunk=0), "chunk: must be an integer >= 1, got 0"),
    "evaluate chunk float": (_ev(chunk=1.5), "chunk: must be an integer >= 1, got 1.5"),
    "evaluate chunk bool": (_ev(chunk=True), "chunk: must be an integer >= 1, got True"),
    "evaluate num_slots text": (_ev(num_slots="x"), "num_slots: must be an integer in 1..15"),
    "evaluate num_slots big": (_ev(num_slots=100), "num_slots: must be an integer in 1..15"),
    "evaluate constraints": (_ev(constraints="none"), "constraints: expected one of"),
    "evaluate ik_config text": (_ev(ik_config="x"), "ik_config: expected IKConfig, got str 'x'"),
    "evaluate restarts 0": (
        _ev(ik_config=M.IKConfig(restarts=0)),
        "ik_config.restarts: must be an integer >= 1, got 0",
    ),
    "evaluate iterations -1": (
        _ev(ik_config=M.IKConfig(iterations=-1)),
        "ik_config.iterations: must be an integer >= 1, got -1",
    ),
    "evaluate physical_reseeds -1": (
        _ev(ik_config=M.IKConfig(physical_reseeds=-1)),
        "ik_config.physical_reseeds: must be an integer >= 0, got -1",
    ),
    "evaluate ik_config switch": (
        _ev(ik_config=M.IKConfig(self_check_misses="no")),
        "ik_config.self_check_misses: expected True or False, got 'no'",
    ),
    "evaluate stage2_fill switch": (
        _ev(ik_config=M.IKConfig(stage2_fill=1)),
        "ik_config.stage2_fill: expected True or False, got 1",
    ),
    "evaluate ik_params text": (_ev(ik_params="x"), "ik_params: expected IKParams, got str"),
    "evaluate damping nan": (
        _ev(ik_params=M.IKParams(damping=NAN)),
        "ik_params.damping: NaN or infinite value",
    ),
    "evaluate max_step 0": (
        _ev(ik_params=M.IKParams(max_step=0.0)),
        "ik_params.max_step: must be a number > 0.0, got 0.0",
    ),
    "evaluate fixed_shapes": (_ev(fixed_shapes="yes"), "fixed_shapes: expected True or False"),
    "evaluate chains text": (_ev(chains="x"), "chains: expected a list of 1 Chain"),
    "evaluate library text": (
        lambda lib: M.evaluate("lib", KNOWN, _tasks()),
        "library: expected Library, got str 'lib'",
    ),
    "evaluate library None": (
        lambda lib: M.evaluate(None, KNOWN, _tasks()),
        "library: expected Library, got NoneType",
    ),
    "evaluate designs int": (
        lambda lib: M.evaluate(lib, 5, _tasks()),
        "designs: expected a Design, a list of module names",
    ),
    # search
    "search w_j inf": (_search(w_j=INF), "w_j: must be a finite number >= 0.0, got inf"),
    "search w_m bool": (_search(w_m=True), "w_m: must be a finite number >= 0.0, got True"),
    "search batch_sizes text": (_search(batch_sizes="x"), "search: batch_sizes: expected a list"),
    "search batch_sizes float": (
        _search(batch_sizes=[1.5]),
        "search: batch_sizes[0]: must be an integer >= 1, got 1.5",
    ),
    "search batch_sizes None": (_search(batch_sizes=None), "search: batch_sizes: expected"),
    "search tasks None": (
        lambda lib: M.search(None, lib, "random", budget=8),
        "search: tasks: expected a file or folder path, got NoneType",
    ),
    "search library int": (
        lambda lib: M.search(_tasks(), 5, "random", budget=8),
        "search: library: expected a file or folder path, got int 5",
    ),
    "search ga text": (_search(method="ga", ga="x"), "search: ga: expected GAConfig, got str"),
    "search ga population 0": (
        _search(method="ga", ga=GAConfig(population=0)),
        "search: ga.population: must be an integer >= 2, got 0",
    ),
    "search ga elites": (
        _search(method="ga", ga=GAConfig(elites=100)),
        "search: ga.elites: must be an integer in 0..31, got 100",
    ),
    "search ga crossover nan": (
        _search(method="ga", ga=GAConfig(crossover_rate=NAN)),
        "search: ga.crossover_rate: must be a finite number in",
    ),
    "search ga mutation 2": (
        _search(method="ga", ga=GAConfig(mutation_rate=2.0)),
        "search: ga.mutation_rate: must be a finite number in [0.0, 1.0]",
    ),
    "search ga shaping_scale 0": (
        _search(method="ga", ga=GAConfig(shaping_scale=0.0)),
        "search: ga.shaping_scale: must be a finite number > 0.0",
    ),
    "search ik_config text": (_search(ik_config="x"), "search: ik_config: expected IKConfig"),
    "search restarts beyond memory": (
        _search(ik_config=M.IKConfig(restarts=10**6)),
        "search: ik_config.restarts: 8,192 targets x 1,000,000 starts per solver call needs",
    ),
    "search final_config None": (
        _search(final_config=None),
        "search: final_config: expected IKConfig, got NoneType",
    ),
    # workspace_map
    "map num_slots 0": (_map(num_slots=0), "num_slots: must be an integer in 1..15, got 0"),
    "map num_slots few": (_map(num_slots=1), "num_slots: 1 < the design's 2 joints"),
    "map payload nan": (_map(payload=NAN), "payload: NaN or infinite value"),
    "map payload negative": (_map(payload=-1.0), "payload: a payload must be 0..100 kg, got -1.0"),
    "map payload text": (_map(payload="x"), "payload: expected numbers"),
    "map payload length": (_map(payload=[1.0, 2.0]), "payload: expected one number or 16"),
    "map devices text": (_map(devices="x"), "devices: expected JAX devices"),
    "map devices int list": (_map(devices=[0]), "devices: expected JAX devices"),
    "map restarts 0": (_map(ik_config=M.IKConfig(restarts=0)), "ik_config.restarts"),
    "map restarts beyond memory": (
        _map(ik_config=M.IKConfig(restarts=10**7)),
        "ik_config.restarts: 4,096 targets x 10,000,000 starts per solver call needs",
    ),
    "map stage2 -1": (
        _map(ik_config=M.IKConfig(stage2_restarts=-1)),
        "ik_config.stage2_restarts: must be an integer >= 0, got -1",
    ),
    "map damping nan": (_map(ik_params=M.IKParams(damping=NAN)), "ik_params.damping: NaN"),
    "map self_margin -1": (
        _map(ik_params=M.IKParams(self_margin=-1.0)),
        "ik_params.self_margin: must be a number >= 0.0, got -1.0",
    ),
    "map library None": (
        lambda lib: workspace_map(None, KNOWN, 16, 0),
        "library: expected Library, got NoneType",
    ),
    "map huge count": (_map(2**70), "targets: a workspace map of"),
    # tasks
    "make_tasks eps_p length": (
        lambda lib: make_tasks([[0.3, 0, 0.5]], [[0, 0, 1]], eps_p=[0.1, 0.2]),
        "eps_p: expected one number or 1 (one per task), got shape (2,)",
    ),
    "check_payloads option": (
        lambda lib: check_payloads(NAN, 1, "--payload"),
        "--payload: NaN or infinite value",
    ),
    "sample_tasks eps_p nan": (
        lambda lib: sample_tasks(0, 3, eps_p=NAN),
        "eps_p: must be a finite number > 0.0, got nan",
    ),
    "sample_tasks eps_n 0": (
        lambda lib: sample_tasks(0, 3, eps_n=0.0),
        "eps_n: must be a finite number > 0.0, got 0.0",
    ),
    "sample_tasks lo text": (lambda lib: sample_tasks(0, 3, lo="x"), "lo: expected numbers"),
    "sample_tasks hi short": (
        lambda lib: sample_tasks(0, 3, hi=[0, 0]),
        "hi: expected 3 numbers x, y, z [m], got [0, 0]",
    ),
    "sample_tasks lo nan": (lambda lib: sample_tasks(0, 3, lo=[NAN, 0, 0]), "lo: NaN"),
    "sample_tasks hi outside": (
        lambda lib: sample_tasks(0, 3, hi=[5, 5, 5]),
        "hi: [5.0, 5.0, 5.0] is outside the task space",
    ),
    "sample_tasks lo above hi": (
        lambda lib: sample_tasks(0, 3, lo=[0.9, 0.9, 0.9], hi=[0.5, 0.5, 1.0]),
        "lo, hi: need lo < hi on every axis",
    ),
    "sample_tasks direction 0": (
        lambda lib: sample_tasks(0, 3, direction=[0, 0, 0]),
        "direction: zero direction [0.0, 0.0, 0.0]",
    ),
    "sample_tasks direction 2": (
        lambda lib: sample_tasks(0, 3, direction=[1, 2]),
        "direction: expected 3 numbers x, y, z, got [1, 2]",
    ),
    # files given as something else than a path
    "load_tasks None": (lambda lib: M.load_tasks(None), "tasks: expected a file or folder path"),
    "load_library int": (lambda lib: M.load_library(5), "library: expected a file or folder path"),
    "load_design None": (lambda lib: M.load_design(None, lib), "path: expected a file or folder"),
    "load_design library": (
        lambda lib: M.load_design("d.json", "lib"),
        "library: expected Library, got str 'lib'",
    ),
    "load_checkpoint None": (lambda lib: M.load_checkpoint(None), "path: expected a file or"),
    "export path None": (lambda lib: M.export_mjcf(lib, KNOWN, None), "path: expected a file"),
    # compiler
    "design_chain num_slots None": (
        lambda lib: M.design_chain(lib, KNOWN, None),
        "num_slots: must be an integer in 1..15, got None",
    ),
    "design_chain num_slots big": (
        lambda lib: M.design_chain(lib, KNOWN, 10**6),
        "num_slots: must be an integer in 1..15, got 1000000",
    ),
    "fk bool": (
        lambda lib: M.forward_kinematics(lib, KNOWN, [True] * 3),
        "q: expected numbers, got a boolean",
    ),
    "fk library None": (
        lambda lib: M.forward_kinematics(None, KNOWN, [0.0] * 3),
        "library: expected Library, got NoneType",
    ),
    "count_designs 0": (
        lambda lib: count_designs(lib, 0),
        "max_modules: must be an integer in 2..15, got 0",
    ),
    "count_designs text": (lambda lib: count_designs(lib, "x"), "max_modules: must be an integer"),
    # training settings
    "TrainConfig num_envs 0": (
        lambda lib: TrainConfig(num_envs=0),
        "num_envs: must be an integer >= 1, got 0",
    ),
    "TrainConfig chunk text": (
        lambda lib: TrainConfig(chunk_size="x"),
        "chunk_size: must be an integer >= 1, got 'x'",
    ),
    "TrainConfig rounds float": (
        lambda lib: TrainConfig(num_rounds=1.5),
        "num_rounds: must be an integer >= 1, got 1.5",
    ),
    "TrainConfig learning_starts": (
        lambda lib: TrainConfig(learning_starts=-1),
        "learning_starts: must be an integer >= 0, got -1",
    ),
    "TrainConfig grad norm nan": (
        lambda lib: TrainConfig(max_grad_norm=NAN),
        "max_grad_norm: must be a finite number > 0.0, got nan",
    ),
    "TrainConfig algo": (lambda lib: TrainConfig(algo="x"), "algo: unknown algo 'x'"),
    "TrainConfig replay": (
        lambda lib: TrainConfig(replay_capacity=4, num_envs=8),
        "replay_capacity: must be >= num_envs (8), got 4",
    ),
    "preset num_envs -1": (
        lambda lib: preset("tiny", num_envs=-1),
        "num_envs: must be an integer >= 1, got -1",
    ),
    "make_train text": (lambda lib: make_train("x"), "config: expected TrainConfig, got str"),
    "run_training gamma": (
        lambda lib: run_training(TrainConfig(), HParams(gamma=1.5), 0),
        "hparams.gamma: must be a number in [0.0, 1.0], got 1.5",
    ),
    "run_training key": (lambda lib: run_training(TrainConfig(), HParams(), "k"), "key: "),
    "run_training env p_o": (
        lambda lib: run_training(TrainConfig(), HParams(env=EnvParams(p_o=5.0)), 0),
        "hparams.env.p_o: must be a number in [0.0, 1.0], got 5.0",
    ),
    "run_training env eps_p": (
        lambda lib: run_training(TrainConfig(), HParams(env=EnvParams(eps_p=0.0)), 0),
        "hparams.env.eps_p: must be a number > 0.0, got 0.0",
    ),
}


def _train_cases(tmp):
    return {
        "train lr nan": (
            _train(tmp, hparams=HParams(learning_rate=NAN)),
            "hparams.learning_rate: NaN or infinite value",
        ),
        "train lr negative": (
            _train(tmp, hparams=HParams(learning_rate=-1.0)),
            "hparams.learning_rate: must be a number > 0.0, got -1.0",
        ),
        "train eps_end": (
            _train(tmp, hparams=HParams(eps_end=-0.1)),
            "hparams.eps_end: must be a number in [0.0, 1.0], got -0.1",
        ),
        "train priority_eps 0": (
            _train(tmp, hparams=HParams(priority_eps=0.0)),
            "hparams.priority_eps: must be a number > 0.0, got 0.0",
        ),
        "train hparams text": (_train(tmp, hparams="x"), "hparams: expected HParams, got str"),
        "train config text": (_train(tmp, config="x"), "config: expected TrainConfig, got str"),
        "train every nan": (
            _train(tmp, checkpoint_every_s=NAN),
            "checkpoint_every_s: must be a finite number >= 0.0, got nan",
        ),
        "train every negative": (
            _train(tmp, checkpoint_every_s=-1.0),
            "checkpoint_every_s: must be a finite number >= 0.0, got -1.0",
        ),
        "train seed 70 bits": (
            _train(tmp, seed=2**70),
            "seed: must be an integer in 0..4294967295",
        ),
        "train seed negative": (_train(tmp, seed=-1), "seed: must be an integer in 0..4294967295"),
        "train tasks text": (_train(tmp, tasks="x"), "tasks: expected Tasks, got str 'x'"),
        "train library int": (lambda lib: train_design(tmp, 5), "library: expected Library"),
        "train out None": (lambda lib: train_design(None), "train: --out: expected a file or"),
    }


TRAIN_CASES = sorted(_train_cases(None))


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.bad_input
def test_bad_value_names_argument_and_value(tiny_library, no_work, case):
    call, message = CASES[case]
    with pytest.raises(M.ModarmError) as info:
        call(tiny_library)
    assert message in str(info.value)


@pytest.mark.parametrize("case", TRAIN_CASES)
@pytest.mark.bad_input
def test_bad_training_setting_names_it_before_training(tiny_library, no_work, tmp_path, case):
    call, message = _train_cases(tmp_path / "run")[case]
    with pytest.raises(M.ModarmError) as info:
        call(tiny_library)
    assert message in str(info.value)
    assert not (tmp_path / "run" / "config.json").exists()  # refused before writing the run


@pytest.mark.bad_input
def test_export_obstacles_are_checked(tiny_library, tmp_path):
    for obstacles, message in (
        ("x", "obstacles: expected numbers"),
        ([[NAN, 0, 0]], "obstacles: NaN or infinite value"),
        ([[0, 0, 0]], "obstacles: expected boxes [K, 2, 3] (lo, hi) [m], got shape (1, 3)"),
        ([[[1, 1, 1], [0, 0, 0]]], "obstacles: every box needs lo < hi"),
    ):
        with pytest.raises(M.DesignError) as info:
            M.export_mjcf(tiny_library, KNOWN, tmp_path / "a.xml", obstacles=obstacles)
        assert message in str(info.value)
    assert not (tmp_path / "a.xml").exists()


@pytest.mark.bad_input
def test_run_sweep_resources_are_checked(tmp_path):
    from modarm_jax.sweep import SweepError, load_sweep, run_sweep

    grid = tmp_path / "g.toml"
    grid.write_text('name = "t"\npreset = "tiny"\nseeds = [0]\n[grid]\nlearning_rate = [1e-3]\n')
    sweep = load_sweep(grid)
    for kw, message in (
        ({"num_cpus": 0}, "num_cpus: must be an integer >= 1, got 0"),
        ({"cpus_per_task": NAN}, "cpus_per_task: must be a finite number >= 0.0, got nan"),
        ({"gpus_per_task": -1.0}, "gpus_per_task: must be a finite number >= 0.0, got -1.0"),
        ({"block": 0}, "block: must be an integer >= 1, got 0"),
        ({"block": "x"}, "block: must be an integer >= 1, got 'x'"),
    ):
        with pytest.raises(SweepError) as info:
            run_sweep(sweep, tmp_path / "out", dry_run=True, log=lambda s: None, **kw)
        assert message in str(info.value)
    with pytest.raises(SweepError, match="sweep: expected Sweep, got str"):
        run_sweep("x", tmp_path / "out", dry_run=True)
    with pytest.raises(SweepError, match="grid: expected a file or folder path, got NoneType"):
        load_sweep(None)


def test_array_and_scalar_checks_share_one_rule():
    """host.check_numbers (arrays) and host.check_number (scalars) refuse the same values."""
    from modarm_jax.host import check_number, check_numbers

    for v in (NAN, INF, -1.0, True, "x"):
        with pytest.raises(M.ModarmError):
            check_number("v", v, 0.0)
        with pytest.raises(M.ModarmError):
            check_numbers("v", [v], 0.0)
    assert check_number("v", 0.5, 0.0, 1.0) == 0.5
    np.testing.assert_array_equal(check_numbers("v", [[0.5, 1.0]], 0.0, 1.0), [[0.5, 1.0]])
    with pytest.raises(M.ModarmError, match=r"v\[0\]\[1\]: must be a number in \[0.0, 1.0\]"):
        check_numbers("v", [[0.5, 2.0]], 0.0, 1.0)


def test_an_infinite_checkpoint_interval_means_only_the_last():
    """inf is the one non-finite interval accepted: a search's own training run uses it."""
    from modarm_jax.rl.training_runs import check_checkpoint_every

    assert check_checkpoint_every("checkpoint_every_s", INF) == INF
    assert check_checkpoint_every("checkpoint_every_s", 0) == 0.0
    with pytest.raises(M.ModarmError, match="checkpoint_every_s: must be a finite number"):
        check_checkpoint_every("checkpoint_every_s", -INF)
