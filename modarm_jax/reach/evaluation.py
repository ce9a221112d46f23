"""evaluate(): every design x every task through the batched IK, scored with the paper's F.

F(C, T) = reach(C, T) - W_J * N_J(C) - W_M * M(C), reach = 10 when the IK meets the position and
direction tolerances inside the joint limits without touching an obstacle, else 0; with the
physical constraints (the default) the solution must also be free of self-collision and hold
the arm and the task's payload within every joint's effort limit.
"""

from __future__ import annotations

import collections
import dataclasses
import warnings

import jax
import numpy as np

from modarm_jax import program_cache
from modarm_jax.errors import ModarmError, TaskError
from modarm_jax.host import (
    check_instance,
    check_int,
    check_memory,
    check_number,
    check_numbers,
    pow2_at_least,
    tree_take,
)
from modarm_jax.ik import (
    Boxes,
    IKConfig,
    IKParams,
    merge_stage2,
    solve_failures,
    solve_on_host,
    with_constraints,
)
from modarm_jax.kinematics import (
    NUM_SLOTS,
    PAIR_BUCKETS,
    SMALL_SLOTS,
    Chain,
    trim_spheres,
    with_self_pairs,
)
from modarm_jax.library import Design, Library, as_designs
from modarm_jax.objective import REACH_REWARD, W_J, W_M, design_cost
from modarm_jax.reach.chain_store import stored_chain
from modarm_jax.tasks import Tasks, inside_boxes, pad_boxes

__all__ = ["DEFAULT_IK", "Evaluation", "evaluate", "cached_chain", "check_weights"]

# The default solver of evaluate and `modarm check`: one re-seeded start per target (which
# also restarts when it lands on a physically infeasible solution: IKConfig.physical_reseeds),
# then at least 3 starts for the failures only (ik.solve_two_stage; more where the second
# stage's power-of-two batch has room: ik.solve_failures), with the first stage's iterations
# so the second stage runs on the first stage's program (one compile per call, not two). On
# forward-kinematics targets it reaches the share 8 starts for every target reach, at several
# times the targets/s (experiments/bench_evaluate.py --defaults).
DEFAULT_IK = IKConfig(stage2_restarts=3, stage2_iterations=IKConfig().iterations)


@dataclasses.dataclass
class Evaluation:
    """Per design x task results (numpy): reached [D,T] bool, q [D,T,S] [rad] (chain order,
    the first num_joints[d] entries are the design's joints), pos_err [D,T] [m], dir_err [D,T]
    (1 - n.n_ee), within_limits, collision_free (obstacles, floor) [D,T] bool, score [D,T] (F);
    self_collision_free [D,T] bool and torque_ratio [D,T] (largest |static torque| / effort over
    the joints at the solution, with the task's payload; <= 1 holds) are measured and required
    under the physical constraints, and None under the paper's."""

    designs: list[Design]
    reached: np.ndarray
    q: np.ndarray
    pos_err: np.ndarray
    dir_err: np.ndarray
    within_limits: np.ndarray
    collision_free: np.ndarray
    score: np.ndarray
    self_collision_free: np.ndarray | None
    torque_ratio: np.ndarray | None
    constraints: str = "physical"

    @property
    def torque_ok(self) -> np.ndarray | None:
        """Static torques within every joint's effort [D,T] (True for joints without efforts);
        None when not measured."""
        return None if self.torque_ratio is None else self.torque_ratio <= 1.0

    @property
    def total_score(self) -> np.ndarray:
        """sum_i F(C, T_i) per design [D]."""
        return self.score.sum(axis=1)

    @property
    def all_reached(self) -> np.ndarray:
        return self.reached.all(axis=1)

    def joint_solution(self, d: int, t: int) -> np.ndarray:
        """q of design d on task t, only the design's actuated joints [rad]."""
        return self.q[d, t, : self.designs[d].num_joints]


def _stack_np(chains: list[Chain]) -> Chain:
    return jax.tree.map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *chains)


BYTES_PER_LANE = 512  # host memory of one (design, task) answer and its inputs [bytes]
# memory of one start of one target inside the solver [bytes] (measured: ~2.3 KB on 8 slots)
SOLVER_LANE_BYTES = 4096
MIN_LANES = 256  # smallest lane batch: a check of a few designs on up to 64 tasks, one program


def _bucket(n: int, chunk: int) -> int:
    """Pad batch sizes to powers of two (>= MIN_LANES, <= chunk) so repeated calls reuse
    compilations."""
    return min(chunk, pow2_at_least(n, MIN_LANES))


_CHAINS: collections.OrderedDict = collections.OrderedDict()  # LRU of compiled chains
_CHAINS_MAX = 256


def cached_chain(design: Design, num_slots: int) -> Chain:
    """compile_chain(design, num_slots) (from the chain store on disk when it has it:
    reach.chain_store), remembered for the last _CHAINS_MAX designs (the same module objects):
    compiling from MJCF costs ~8 ms per design, and a search's final check often meets designs
    already checked."""
    key = (tuple(map(id, design.modules)), num_slots)
    hit = _CHAINS.get(key)
    if hit is not None and all(a is b for a, b in zip(hit[0], design.modules, strict=True)):
        _CHAINS.move_to_end(key)
        return hit[1]
    chain = stored_chain(design, num_slots)  # MuJoCo's compiler loads only when not stored
    _CHAINS[key] = (design.modules, chain)  # holding the modules keeps their ids unique
    if len(_CHAINS) > _CHAINS_MAX:
        _CHAINS.popitem(last=False)
    return chain


def evaluate(
    library: Library,
    designs,
    tasks: Tasks,
    key: jax.Array | None = None,
    ik_config: IKConfig | None = None,
    ik_params: IKParams | None = None,
    w_j: float = W_J,
    w_m: float = W_M,
    num_slots: int | None = None,
    chunk: int = 4096,
    chains: list[Chain] | None = None,
    fixed_shapes: bool = False,
    constraints: str | None = None,
) -> Evaluation:
    """Evaluate designs (Design, names, or a list of them) on tasks with the batched IK.

    ik_config: the solver (default DEFAULT_IK: one start per target, then 3 or more for the
    failures).
    constraints: "physical" (no self-collision, static joint torques with the task's payload
    within the efforts; DEFAULT_IK's) or "paper" (the paper's acceptance); None: as ik_config
    says.
    The solver works to the strictest tolerance among the tasks; `reached` is then judged per
    task with its own eps_p / eps_n. Lanes (design, task) run in chunks of at most `chunk`.
    num_slots: padded joint slots; None picks 8 when every design has at most 8 joints, else 15
    (fewer slots: less work per iteration and a shorter compile). Shapes come from a few fixed
    buckets (slots 8 / 15, kinematics.SPHERE_BUCKETS, tasks.BOX_BUCKETS, lanes powers of two
    from MIN_LANES to chunk; one design: its self-collision pair list, kinematics.PAIR_BUCKETS), so
    calls on other designs and tasks reuse the compiled programs.
    fixed_shapes: keep the full padded sphere count instead of its bucket (one program per slot
    count whatever the designs; for many small calls, e.g. every search's final check).
    """
    if not isinstance(tasks, Tasks):
        raise TaskError(f"tasks: expected Tasks (load_tasks, make_tasks or sample_tasks), got "
                        f"{type(tasks).__name__}")  # fmt: skip
    ds = as_designs(library, designs)  # checks the library too
    n = len(ds) * len(tasks)
    check_memory("evaluate", n * BYTES_PER_LANE, f"{len(ds):,} designs x {len(tasks):,} tasks")
    w_j, w_m = check_weights(w_j, w_m)
    chunk = check_int("chunk", chunk, 1)
    if num_slots is not None:
        num_slots = check_int("num_slots", num_slots, 1, NUM_SLOTS)
    if not isinstance(fixed_shapes, bool):
        raise ModarmError(f"fixed_shapes: expected True or False, got {fixed_shapes!r}")
    cfg = with_constraints(check_config(ik_config or DEFAULT_IK), constraints)
    check_solver_memory("ik_config", _bucket(n, chunk), cfg)
    prm = check_params(ik_params or IKParams())
    if chains is None:
        chains = _design_chains(ds, num_slots, fixed_shapes)
    elif not isinstance(chains, list | tuple) or len(chains) != len(ds):
        raise ModarmError(f"chains: expected a list of {len(ds)} Chain (one per design), got "
                          f"{type(chains).__name__}")  # fmt: skip
    key = program_cache.as_key(key)
    if cfg.torques:
        warn_without_efforts(library)
    eps_p = np.asarray(tasks.eps_p, dtype=np.float64)
    eps_n = np.asarray(tasks.eps_n, dtype=np.float64)
    prm = prm.replace(eps_p=float(eps_p.min()), eps_n=float(eps_n.min()))
    stacked = _stack_np(chains)
    if cfg.self_collision:
        stacked = _with_pair_lists(stacked, chains, float(prm.self_margin), fixed_shapes)
    lanes = _solve_lanes(stacked, len(ds), tasks, key, cfg, prm, chunk)
    return _evaluation(ds, tasks, lanes, eps_p, eps_n, w_j, w_m, cfg)


def check_weights(w_j, w_m) -> tuple[float, float]:
    """The cost weights w_j [1/joint] and w_m [1/kg] of F as floats: finite numbers >= 0
    (ModarmError naming the weight and value)."""
    return check_number("w_j", w_j, 0.0), check_number("w_m", w_m, 0.0)


def _design_chains(ds: list[Design], num_slots: int | None, fixed_shapes: bool) -> list[Chain]:
    """The designs' chains for the solver, with num_slots joint slots (None: SMALL_SLOTS when
    every design has at most that many joints, else NUM_SLOTS); spheres trimmed to the most
    any design needs unless fixed_shapes."""
    if num_slots is None:
        small = max(d.num_joints for d in ds) <= SMALL_SLOTS
        num_slots = SMALL_SLOTS if small else NUM_SLOTS
    chains = [cached_chain(d, num_slots) for d in ds]
    if not fixed_shapes:
        chains = trim_spheres(chains)
    return chains


# pair-list length of a multi-design evaluate (and of fixed shapes): one program whatever the
# designs; a design with more listed pairs sends the call to the all-pairs check
MULTI_PAIRS = PAIR_BUCKETS[1]


def _with_pair_lists(stacked: Chain, chains: list[Chain], margin: float, fixed: bool) -> Chain:
    """stacked with each design's self-collision pair list (kinematics.with_self_pairs, kept
    per chain): one design, the shortest of PAIR_BUCKETS; several designs (or fixed_shapes),
    MULTI_PAIRS each, or none (all pairs) when a design has more."""
    lists = [with_self_pairs(c, margin).sphere_pairs for c in chains]
    if len(chains) == 1 and not fixed:
        return stacked.replace(sphere_pairs=None if lists[0] is None else lists[0][None])
    if any(p is None or p.shape[0] > MULTI_PAIRS for p in lists):
        return stacked
    out = np.zeros((len(chains), MULTI_PAIRS, 2), np.int32)
    for d, p in enumerate(lists):
        out[d, : p.shape[0]] = p
    return stacked.replace(sphere_pairs=out)


def _solve_lanes(
    stacked: Chain,
    D: int,
    tasks: Tasks,
    key: jax.Array,
    cfg: IKConfig,
    prm: IKParams,
    chunk: int,
) -> dict[str, np.ndarray]:
    """`solve` on every lane (design d, task t), d-major, in chunks of at most `chunk` lanes
    padded to a bucket size (chunk c uses fold_in(k1, c)), then ik.solve_failures on every
    lane that failed (key k2; k1, k2 = split(key)). Returns [D*T] arrays
    within_limits, collision_free, pos_err, dir_err and q [D*T, S]."""
    T = len(tasks)
    t_pos = np.asarray(tasks.position)
    t_dir = np.asarray(tasks.direction)
    t_pay = np.asarray(tasks.payload, np.float32)
    padded = pad_boxes(tasks)  # a box bucket: a few more or fewer obstacles share the program
    b_lo, b_hi, b_mask = (np.asarray(x) for x in (padded.box_lo, padded.box_hi, padded.box_mask))
    lanes_d = np.repeat(np.arange(D), T)
    lanes_t = np.tile(np.arange(T), D)
    n = D * T

    shared = tree_take(stacked, 0) if D == 1 else None

    def inputs(lanes):
        d_idx, t_idx = lanes_d[lanes], lanes_t[lanes]
        chain = shared if shared is not None else tree_take(stacked, d_idx)
        boxes = Boxes(lo=b_lo[t_idx], hi=b_hi[t_idx], mask=b_mask[t_idx])
        return chain, t_pos[t_idx], t_dir[t_idx], boxes, t_pay[t_idx]

    k1, k2 = program_cache.split(key)
    parts, B_max = [], 0
    for c, start in enumerate(range(0, n, chunk)):
        idx = np.arange(start, min(n, start + chunk))
        B = _bucket(len(idx), chunk)
        B_max = max(B_max, B)
        ch, tp, td, bx, pay = inputs(np.concatenate([idx, np.full(B - len(idx), idx[0])]))
        res = solve_on_host(ch, tp, td, program_cache.fold_in(k1, c), bx, cfg, prm, pay)
        parts.append(tree_take(res, slice(0, len(idx))))
    res = jax.tree.map(lambda *xs: np.concatenate(xs), *parts)
    fail = np.flatnonzero(~np.asarray(res.reached))
    if fail.size and cfg.has_stage2:
        res2 = solve_failures(lambda i: inputs(fail[i]), fail.size, k2, cfg, prm, B_max)
        res = merge_stage2(res, fail, res2, prm)
    flags = ("within_limits", "collision_free", "self_collision_free")
    out = {name: np.asarray(getattr(res, name)) for name in flags}
    floats = ("pos_err", "dir_err", "q", "torque_ratio")
    out |= {name: np.asarray(getattr(res, name), np.float64) for name in floats}
    return out


def _evaluation(
    ds: list[Design],
    tasks: Tasks,
    lanes: dict[str, np.ndarray],
    eps_p: np.ndarray,
    eps_n: np.ndarray,
    w_j: float,
    w_m: float,
    cfg: IKConfig,
) -> Evaluation:
    """The Evaluation of the solved lanes: reached judged per task with its own tolerances (a
    target inside an obstacle is unreachable, whatever the arm does) and the checks cfg makes,
    scored with F."""
    D, T = len(ds), len(tasks)
    lanes_t = np.tile(np.arange(T), D)
    ok = (
        (lanes["pos_err"] <= eps_p[lanes_t])
        & (lanes["dir_err"] <= eps_n[lanes_t])
        & lanes["within_limits"]
        & lanes["collision_free"]
        & lanes["self_collision_free"]
        & (lanes["torque_ratio"] <= 1.0)
    )
    b_lo, b_hi, b_mask = (np.asarray(x) for x in (tasks.box_lo, tasks.box_hi, tasks.box_mask))
    inside = inside_boxes(np.asarray(tasks.position), b_lo, b_hi, b_mask)
    ok &= ~inside[lanes_t]
    nj = np.array([d.num_joints for d in ds], dtype=np.float64)
    mass = np.array([d.mass for d in ds])
    reached = ok.reshape(D, T)
    score = REACH_REWARD * reached - design_cost(nj, mass, w_j, w_m)[:, None]
    return Evaluation(
        designs=ds,
        reached=reached,
        q=lanes["q"].reshape(D, T, lanes["q"].shape[-1]),
        pos_err=lanes["pos_err"].reshape(D, T),
        dir_err=lanes["dir_err"].reshape(D, T),
        within_limits=lanes["within_limits"].reshape(D, T),
        collision_free=lanes["collision_free"].reshape(D, T),
        score=score,
        self_collision_free=lanes["self_collision_free"].reshape(D, T)
        if cfg.self_collision
        else None,
        torque_ratio=lanes["torque_ratio"].reshape(D, T) if cfg.torques else None,
        constraints=_constraints_name(cfg),
    )


def _constraints_name(cfg: IKConfig) -> str:
    """ "physical", "paper" or "custom" (one of the two physical checks on)."""
    if cfg.self_collision and cfg.torques:
        return "physical"
    return "custom" if cfg.self_collision or cfg.torques else "paper"


_WARNED: set[str] = set()


def warn_without_efforts(library: Library) -> None:
    """Say once per library (on stderr, as a warning) that no joint carries an effort limit,
    so the static torque check passes every solution."""
    if any(np.isfinite(j.effort) for m in library.modules for j in m.joints):
        return
    if str(library.path) not in _WARNED:
        _WARNED.add(str(library.path))
        warnings.warn(
            f"library {library.path}: no joint has an effort limit (URDF <limit effort>), so "
            "the static joint torque check is skipped",
            stacklevel=3,
        )


# the lowest value of each IKConfig count (stage 2 and the re-seeding may be off: 0)
_CONFIG_LOW = {"iterations": 1, "restarts": 1, "reseed_every": 0, "stage2_restarts": 0,
               "stage2_iterations": 0, "stage2_min_batch": 1, "collision_candidates": 0,
               "physical_reseeds": 0}  # fmt: skip
# the range of each IKParams number: (lo, lo_open); the tolerances and step sizes are > 0
_PARAMS_LOW = {"damping": (0.0, True), "eps_p": (0.0, True), "eps_n": (0.0, True),
               "max_step": (0.0, True), "null_gain": (0.0, False), "dir_weight": (0.0, False),
               "max_err": (0.0, True), "keep_p": (0.0, False), "keep_n": (0.0, False),
               "self_margin": (0.0, False)}  # fmt: skip


# IKConfig's on/off settings: the fields whose default is a bool
_CONFIG_SWITCHES = tuple(
    f.name for f in dataclasses.fields(IKConfig) if isinstance(f.default, bool)
)


def check_config(config, field: str = "ik_config", error: type[ModarmError] = ModarmError):
    """config when it is an IKConfig whose counts are integers in range (iterations, restarts
    >= 1; the others >= 0) and whose switches are booleans; else `error` naming the field."""
    check_instance(field, config, IKConfig, error)
    for name, lo in _CONFIG_LOW.items():
        check_int(f"{field}.{name}", getattr(config, name), lo, error=error)
    for name in _CONFIG_SWITCHES:
        if not isinstance(getattr(config, name), bool):
            raise error(f"{field}.{name}: expected True or False, got {getattr(config, name)!r}")
    return config


def check_solver_memory(
    field: str, lanes: int, config: IKConfig, error: type[ModarmError] = ModarmError
) -> None:
    """Refuse (`error` naming the field's restarts) a solver call of `lanes` targets whose
    starts (config.restarts, or stage2_restarts if more) would not fit the free memory."""
    starts = max(config.restarts, config.stage2_restarts)
    check_memory(f"{field}.restarts", lanes * starts * SOLVER_LANE_BYTES,
                 f"{lanes:,} targets x {starts:,} starts per solver call", error)  # fmt: skip


def check_params(params, field: str = "ik_params", error: type[ModarmError] = ModarmError):
    """params when it is an IKParams of finite numbers (or arrays of them), the tolerances and
    step sizes > 0, the gains and margins >= 0; else `error` naming the field and value."""
    check_instance(field, params, IKParams, error)
    for name, (lo, lo_open) in _PARAMS_LOW.items():
        check_numbers(f"{field}.{name}", getattr(params, name), lo, None, error, lo_open)
    return params
