"""Frozen dataclass pytrees for the engine core: `dataclass` and `field(pytree_node=False)` as in
flax.struct, built on jax.tree_util.register_dataclass, so that the core (tasks, kinematics, ik,
reach, design search) does not import flax (whose package imports flax.linen and its
dependencies: ~0.5 s at every start). Training code, which needs flax anyway, uses flax.struct."""

from __future__ import annotations

import dataclasses
from typing import Any, TypeVar, dataclass_transform

import jax

__all__ = ["dataclass", "field"]

_T = TypeVar("_T")


def field(pytree_node: bool = True, **kwargs: Any) -> Any:
    """A dataclass field; pytree_node=False makes it static (part of the tree structure:
    hashable, not traced)."""
    metadata = {**kwargs.pop("metadata", {}), "pytree_node": pytree_node}
    return dataclasses.field(metadata=metadata, **kwargs)


def _replace(self, **updates):
    """A copy with the given fields replaced."""
    return dataclasses.replace(self, **updates)


@dataclass_transform(field_specifiers=(field,), frozen_default=True)
def dataclass(cls: type[_T]) -> type[_T]:
    """A frozen dataclass registered as a pytree (fields are children unless
    field(pytree_node=False)), with `.replace(**updates)`."""
    cls = dataclasses.dataclass(frozen=True)(cls)
    fields = dataclasses.fields(cls)  # type: ignore[arg-type]
    data = [f.name for f in fields if f.metadata.get("pytree_node", True)]
    meta = [f.name for f in fields if not f.metadata.get("pytree_node", True)]
    jax.tree_util.register_dataclass(cls, data_fields=data, meta_fields=meta)
    cls.replace = _replace  # type: ignore[attr-defined]
    return cls
