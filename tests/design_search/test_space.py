"""The design space: one-step changes toward lighter designs."""

from __future__ import annotations

from helpers import KNOWN


def test_lighter_neighbours_are_lighter_fitting_one_step_changes(tiny_library):
    from modarm_jax.design_search import lighter_neighbours, module_sets

    s = module_sets(tiny_library)
    mass = {m.name: m.mass for m in tiny_library.modules}
    d = KNOWN
    nb = lighter_neighbours(d, s, mass)
    total = sum(mass[x] for x in d)
    assert nb and len(set(nb)) == len(nb)
    for c in nb:
        assert sum(mass[x] for x in c) < total
        tiny_library.design(c)  # valid: base first, end-effector last
        assert len(c) == len(d) - 1 or sum(a != b for a, b in zip(c, d, strict=True)) == 1
    for p in range(1, len(d) - 1):  # every single deletion of a middle module is offered
        assert (*d[:p], *d[p + 1 :]) in nb
