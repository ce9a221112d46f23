"""The design space: valid designs (a base, middle modules, an end-effector last, fitting the
library's connector rules) counted, enumerated shortest first and sampled, and the one-step
changes the searches make (mutate, crossover, lighter neighbours)."""

from __future__ import annotations

import itertools
from collections.abc import Iterator, Sequence
from typing import NamedTuple

import numpy as np

from modarm_jax.errors import ModarmError
from modarm_jax.host import check_int
from modarm_jax.library import Library
from modarm_jax.objective import NMAX

__all__ = [
    "ModuleSets",
    "module_sets",
    "count_designs",
    "enumerate_designs",
    "random_design",
    "sample_design",
    "mutate",
    "crossover",
    "lighter_neighbours",
]


class ModuleSets(NamedTuple):
    """A library's module names by place in a design (base, middle, end-effector) and its
    connector rules."""

    bases: tuple[str, ...]
    middles: tuple[str, ...]
    ends: tuple[str, ...]
    nxt: dict[str, frozenset[str]] | None = None  # connector rules: name -> names that fit after


def module_sets(library: Library) -> ModuleSets:
    """The library's bases, middle modules and end-effectors (library order) and, when it has
    connector rules, which modules fit after each."""
    nxt = None
    if library.has_connector_rules:
        F, names = library.follow_matrix, library.names
        nxt = {a: frozenset(b for j, b in enumerate(names) if F[i, j]) for i, a in enumerate(names)}
    return ModuleSets(
        bases=tuple(m.name for m in library.modules if m.kind == "base"),
        middles=tuple(m.name for m in library.modules if m.kind != "base" and not m.end_effector),
        ends=tuple(m.name for m in library.modules if m.kind != "base" and m.end_effector),
        nxt=nxt,
    )


def _fits(s: ModuleSets, d: Sequence[str]) -> bool:
    """Every neighbouring pair of d fits by the connector rules (True without rules)."""
    return s.nxt is None or all(b in s.nxt[a] for a, b in itertools.pairwise(d))


def count_designs(library: Library, max_modules: int) -> int:
    """Number of valid complete designs with 2..max_modules modules (base, middles, end),
    respecting the library's connector rules; max_modules 2..NMAX."""
    max_modules = check_int("max_modules", max_modules, 2, NMAX)
    s = module_sets(library)
    if (nxt := s.nxt) is not None:
        total, ways = 0, dict.fromkeys(s.bases, 1)  # ways: prefixes ending in each module
        for _ in range(max_modules - 1):
            total += sum(w for a, w in ways.items() for e in s.ends if e in nxt[a])
            step: dict[str, int] = {}
            for a, w in ways.items():
                for m in nxt[a].intersection(s.middles):
                    step[m] = step.get(m, 0) + w
            ways = step
        return total
    return len(s.bases) * len(s.ends) * sum(len(s.middles) ** k for k in range(max_modules - 1))


def _enumerate_fitting(s: ModuleSets, max_modules: int) -> Iterator[tuple[str, ...]]:
    """enumerate_designs under connector rules: the same order, pruned depth-first."""
    nxt = s.nxt
    assert nxt is not None

    def mids(prev: str, k: int) -> Iterator[tuple[str, ...]]:
        if k == 0:
            yield ()
            return
        for m in s.middles:
            if m in nxt[prev]:
                for rest in mids(m, k - 1):
                    yield (m, *rest)

    for k in range(max_modules - 1):
        for base in s.bases:
            for mid in mids(base, k):
                last = mid[-1] if mid else base
                for end in s.ends:
                    if end in nxt[last]:
                        yield (base, *mid, end)


def enumerate_designs(library: Library, max_modules: int) -> Iterator[tuple[str, ...]]:
    """Every valid complete design up to max_modules modules, shortest first (respecting the
    library's connector rules)."""
    s = module_sets(library)
    if s.nxt is not None:
        yield from _enumerate_fitting(s, max_modules)
        return
    for k in range(max_modules - 1):
        for base in s.bases:
            for mid in itertools.product(s.middles, repeat=k):
                for end in s.ends:
                    yield (base, *mid, end)


def random_design(rng: np.random.Generator, library: Library, max_modules: int) -> tuple[str, ...]:
    """A uniformly random valid design: length uniform in 2..max_modules, modules uniform.
    With connector rules: length uniform among the feasible ones, each module uniform among
    those that fit after the previous one and can still be completed."""
    return sample_design(rng, module_sets(library), max_modules)


def _random_fitting(rng, s: ModuleSets, max_modules: int) -> tuple[str, ...]:
    nxt = s.nxt
    assert nxt is not None
    ends, mids = frozenset(s.ends), frozenset(s.middles)
    # fin[j]: modules after which exactly j more middles and an end-effector can follow
    fin = [frozenset(a for a in (*s.bases, *s.middles) if nxt[a] & ends)]
    for _ in range(max_modules - 2):
        fin.append(frozenset(a for a in (*s.bases, *s.middles) if nxt[a] & mids & fin[-1]))
    ks = [k for k in range(max_modules - 1) if any(b in fin[k] for b in s.bases)]
    if not ks:
        raise ModarmError(
            f"the connector rules allow no complete design of up to {max_modules} modules"
        )
    k = ks[int(rng.integers(len(ks)))]
    bases = [b for b in s.bases if b in fin[k]]
    d = [bases[int(rng.integers(len(bases)))]]
    for j in range(k, 0, -1):
        cands = [m for m in s.middles if m in nxt[d[-1]] and m in fin[j - 1]]
        d.append(cands[int(rng.integers(len(cands)))])
    last = [e for e in s.ends if e in nxt[d[-1]]]
    d.append(last[int(rng.integers(len(last)))])
    return tuple(d)


def sample_design(rng, s: ModuleSets, max_modules: int) -> tuple[str, ...]:
    """random_design from the module sets of a library."""
    if s.nxt is not None:
        return _random_fitting(rng, s, max_modules)
    k = int(rng.integers(0, max_modules - 1)) if s.middles else 0
    mids = [s.middles[i] for i in rng.integers(0, max(1, len(s.middles)), size=k)]
    return (s.bases[rng.integers(len(s.bases))], *mids, s.ends[rng.integers(len(s.ends))])


def _mutate_fitting(rng, d: tuple[str, ...], s: ModuleSets, max_modules: int) -> tuple[str, ...]:
    """mutate under connector rules: an op uniform among those with a fitting result, then a
    result uniform among that op's fitting ones (d itself when none fits)."""
    ok = s.nxt
    assert ok is not None
    n = len(d)
    ins, dele, repl = [], [], []
    if n < max_modules:
        for p in range(1, n):
            ins += [(*d[:p], m, *d[p:]) for m in s.middles if m in ok[d[p - 1]] and d[p] in ok[m]]
    for p in range(1, n - 1):
        if d[p + 1] in ok[d[p - 1]]:
            dele.append((*d[:p], *d[p + 1 :]))
    for p in range(n):
        pool = s.bases if p == 0 else s.ends if p == n - 1 else s.middles
        for x in pool:
            if x != d[p] and (p == 0 or x in ok[d[p - 1]]) and (p == n - 1 or d[p + 1] in ok[x]):
                repl.append((*d[:p], x, *d[p + 1 :]))
    live = [c for c in (ins, dele, repl) if c]
    if not live:
        return d
    pick = live[int(rng.integers(len(live)))]
    return pick[int(rng.integers(len(pick)))]


def mutate(rng, d: tuple[str, ...], s: ModuleSets, max_modules: int) -> tuple[str, ...]:
    """d with one module inserted, deleted or replaced (the op uniform among the possible ones,
    up to max_modules modules); under connector rules only fitting results."""
    if s.nxt is not None:
        return _mutate_fitting(rng, d, s, max_modules)
    base, mids, end = d[0], list(d[1:-1]), d[-1]
    ops = ["replace"]
    if s.middles and len(d) < max_modules:
        ops.append("insert")
    if mids:
        ops.append("delete")
    op = ops[rng.integers(len(ops))]
    if op == "insert":
        mids.insert(int(rng.integers(len(mids) + 1)), s.middles[rng.integers(len(s.middles))])
    elif op == "delete":
        del mids[int(rng.integers(len(mids)))]
    else:
        p = int(rng.integers(len(d)))
        if p == 0:
            base = s.bases[rng.integers(len(s.bases))]
        elif p == len(d) - 1:
            end = s.ends[rng.integers(len(s.ends))]
        else:
            mids[p - 1] = s.middles[rng.integers(len(s.middles))]
    return (base, *mids, end)


def crossover(
    rng, a: tuple[str, ...], b: tuple[str, ...], max_modules: int, s: ModuleSets | None = None
) -> tuple[str, ...]:
    """One-point crossover on the middle parts: a's base and middles up to a cut, then b's
    middles from a cut and b's end-effector (length capped at max_modules). With connector
    rules (s.nxt) the cut pair is uniform among those giving a fitting child (else a)."""
    ma, mb = a[1:-1], b[1:-1]
    if s is not None and s.nxt is not None:
        kids = [
            c
            for i in range(len(ma) + 1)
            for j in range(len(mb) + 1)
            if _fits(s, c := (a[0], *(ma[:i] + mb[j:])[: max_modules - 2], b[-1]))
        ]
        return kids[int(rng.integers(len(kids)))] if kids else a
    i = int(rng.integers(len(ma) + 1))
    j = int(rng.integers(len(mb) + 1))
    mids = (ma[:i] + mb[j:])[: max_modules - 2]
    return (a[0], *mids, b[-1])


def lighter_neighbours(d: tuple[str, ...], s: ModuleSets, mass: dict) -> list[tuple[str, ...]]:
    """Designs one step lighter than d: one middle module deleted, or one module replaced by a
    lighter one of the same place (base, middle, end-effector), fitting the connector rules."""
    out = [(*d[:p], *d[p + 1 :]) for p in range(1, len(d) - 1)]
    for p in range(len(d)):
        pool = s.bases if p == 0 else s.ends if p == len(d) - 1 else s.middles
        out += [(*d[:p], x, *d[p + 1 :]) for x in pool if mass[x] < mass[d[p]]]
    return [c for c in dict.fromkeys(out) if _fits(s, c)]
