"""The search methods that spend a scorer's budget: exhaustive enumeration, random sampling,
a genetic algorithm (GAConfig) and a local search toward lighter designs."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np

from modarm_jax.design_search.scorer import Scorer, ranked, score_new
from modarm_jax.design_search.space import (
    crossover,
    enumerate_designs,
    lighter_neighbours,
    module_sets,
    mutate,
    sample_design,
)
from modarm_jax.host import check_instance, check_int, check_number
from modarm_jax.library import Library

__all__ = ["GAConfig"]


@dataclasses.dataclass(frozen=True)
class GAConfig:
    """Genetic algorithm settings. population: designs per generation; elites: best designs
    copied unchanged; tournament: tournament size of the parent selection; crossover_rate:
    probability of a one-point crossover on the middle parts; mutation_rate: probability of one
    mutation (insert / delete / replace a module) per child; max_stall: stop after this many
    generations without a new (unscored) design; immigrants: share of a generation filled with
    fresh random designs when too few children are new (keeps the budget in use).
    shaping: selection only (the result is ranked by the true sum_i F): each unreached task adds
    shaping * exp(-pos_err / shaping_scale [m] - dir_err / 0.5), so that designs that get close
    to a target win tournaments over designs that are merely cheap (0 = pure sum_i F)."""

    population: int = 32
    elites: int = 2
    tournament: int = 3
    crossover_rate: float = 0.7
    mutation_rate: float = 0.6
    max_stall: int = 30
    immigrants: float = 0.25
    shaping: float = 4.0
    shaping_scale: float = 0.1


# each GAConfig field: (integer?, lo, hi); rates and shares are probabilities
_GA_RANGES = {"population": (True, 2, None), "elites": (True, 0, None), "tournament": (True, 1, None),
              "crossover_rate": (False, 0.0, 1.0), "mutation_rate": (False, 0.0, 1.0),
              "max_stall": (True, 1, None), "immigrants": (False, 0.0, 1.0),
              "shaping": (False, 0.0, None), "shaping_scale": (False, 0.0, None)}  # fmt: skip


def check_ga(ga) -> GAConfig:
    """ga when it is a GAConfig with every field in range (elites fewer than the population,
    shaping_scale > 0); else a ModarmError naming the field and value."""
    check_instance("search: ga", ga, GAConfig)
    for name, (integer, lo, hi) in _GA_RANGES.items():
        field, v = f"search: ga.{name}", getattr(ga, name)
        if integer:
            check_int(field, v, lo, hi)
        else:
            check_number(field, v, lo, hi, lo_open=name == "shaping_scale")
    check_int("search: ga.elites", ga.elites, 0, ga.population - 1)
    return ga


def run_exhaustive(sc: Scorer, library: Library, max_modules: int, rng) -> None:
    """Score every valid design up to max_modules modules, shortest first (within the budget)."""
    chunk = max(sc.batch_sizes)
    it = enumerate_designs(library, max_modules)
    while sc.remaining > 0:
        batch = list(itertools.islice(it, min(chunk, sc.remaining)))
        if not batch:
            return
        score_new(sc, batch)


def run_random(sc: Scorer, library: Library, max_modules: int, rng) -> None:
    """Score random designs (random_design) until the budget is spent or new ones run out."""
    s = module_sets(library)
    chunk = max(sc.batch_sizes)
    attempts = 0
    while sc.remaining > 0 and attempts < 50 * sc.budget + 1000:
        want = min(chunk, sc.remaining)
        batch: dict = {}
        while len(batch) < want and attempts < 50 * sc.budget + 1000:
            attempts += 1
            d = sample_design(rng, s, max_modules)
            if d not in sc.cache:
                batch[d] = None
        if not batch:
            return
        score_new(sc, batch)


def run_ga(sc: Scorer, library: Library, max_modules: int, rng, cfg: GAConfig, seeds=()) -> None:
    """The GA; `seeds` (already scored designs, best first) fill up to half of the first
    population, random designs the rest (keeps it diverse)."""
    s = module_sets(library)
    P = max(2, cfg.population)
    pop: list = [d for d in seeds if d in sc.cache][: P // 2]
    tries = 0
    while len(pop) < min(P, sc.remaining) and tries < 100 * P:
        tries += 1
        d = sample_design(rng, s, max_modules)
        if d not in pop:
            pop.append(d)
    score_new(sc, pop)
    pop = [d for d in pop if d in sc.cache]

    def fit(d):
        e = sc.cache[d]
        bonus = np.exp(-e.pos_err / cfg.shaping_scale - e.dir_err / 0.5) * ~e.reached
        return e.total + cfg.shaping * float(bonus.sum())

    def tournament():
        k = rng.integers(0, len(pop), size=min(cfg.tournament, len(pop)))
        return max((pop[i] for i in k), key=fit)

    stall = 0
    while sc.remaining > 0 and stall < cfg.max_stall and pop:
        ranked = sorted(pop, key=lambda d: (-fit(d), len(d), d))
        elites = ranked[: cfg.elites]
        children: list = []
        for _ in range(10 * P):
            if len(children) >= P - len(elites):
                break
            a = tournament()
            c = (
                crossover(rng, a, tournament(), max_modules, s)
                if rng.random() < cfg.crossover_rate
                else a
            )
            if rng.random() < cfg.mutation_rate or c in sc.cache:
                c = mutate(rng, c, s, max_modules)
            children.append(c)
        n_new = score_new(sc, children)
        want = int(np.ceil(cfg.immigrants * P))
        if n_new < want and sc.remaining > 0:  # converged: add fresh random designs
            imm: dict = {}
            for _ in range(50 * P):
                if len(imm) >= want - n_new:
                    break
                d = sample_design(rng, s, max_modules)
                if d not in sc.cache:
                    imm[d] = None
            n_new += score_new(sc, imm)
            children += list(imm)
        stall = 0 if n_new else stall + 1
        children = [c for c in children if c in sc.cache]
        pop = elites + children
        if len(pop) < P:  # keep the population size with the next best designs
            extra = [d for d in ranked if d not in pop][: P - len(pop)]
            pop += extra


def run_lighten(sc: Scorer, library: Library, starts: int = 3) -> None:
    """Local search from each of the `starts` best designs so far: score the lighter neighbours
    of the current design and move to the best of them while it beats the current one (a
    lighter design reaching as many tasks scores higher), until none does or the budget ends."""
    s = module_sets(library)
    mass = {m.name: m.mass for m in library.modules}
    for cur, _ in ranked(sc)[:starts]:
        while sc.remaining > 0:
            nb = lighter_neighbours(cur, s, mass)
            score_new(sc, nb)
            scored = [c for c in nb if c in sc.cache]
            if not scored:
                break
            best = max(scored, key=lambda c: (sc.cache[c].total, -len(c)))
            if sc.cache[best].total <= sc.cache[cur].total:
                break
            cur = best
