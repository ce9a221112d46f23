"""Module library: module URDFs, connectors, library folders, designs and the Timor import."""

import importlib

from modarm_jax.library.loader import (
    Library,
    as_design,
    as_designs,
    default_library_path,
    load_design,
    load_library,
)
from modarm_jax.library.modules import NMAX, Connector, Design, Geom, LinkInfo, Module, PathJoint
from modarm_jax.library.urdf import load_module

__all__ = [
    "default_library_path",
    "as_design",
    "as_designs",
    "Library",
    "load_library",
    "load_design",
    "Connector",
    "Geom",
    "LinkInfo",
    "PathJoint",
    "Module",
    "Design",
    "NMAX",
    "PLACEHOLDER_MASS",
    "MESH_PAD",
    "ImportedModule",
    "SkippedModule",
    "ImportReport",
    "import_timor",
    "load_module",
]


_LAZY = {
    "PLACEHOLDER_MASS": "timor_convert",
    "MESH_PAD": "timor_geometry",
    "ImportedModule": "timor_import",
    "SkippedModule": "timor_import",
    "ImportReport": "timor_import",
    "import_timor": "timor_import",
}


def __getattr__(name: str):
    """Names of the submodules in _LAZY load on first use."""
    if name in _LAZY:
        return getattr(importlib.import_module(f"{__name__}.{_LAZY[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
