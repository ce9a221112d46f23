"""Module library: module URDFs, connectors, library folders, designs and the Timor import."""

import importlib

from modarm_jax.library.core import (
    NMAX,
    Connector,
    Design,
    Geom,
    Library,
    LinkInfo,
    Module,
    PathJoint,
    as_design,
    as_designs,
    default_library_path,
    load_design,
    load_library,
    load_module,
)

__all__ = [
    "default_library_path",
    "as_design",
    "as_designs",
    "Connector",
    "Geom",
    "LinkInfo",
    "PathJoint",
    "Module",
    "Library",
    "Design",
    "load_library",
    "load_module",
    "load_design",
    "NMAX",
    "ImportedModule",
    "SkippedModule",
    "ImportReport",
    "import_timor",
    "add_import_parser",
    "cmd_import",
    "MESH_PAD",
    "PLACEHOLDER_MASS",
]


_LAZY = {
    "ImportedModule": "timor",
    "SkippedModule": "timor",
    "ImportReport": "timor",
    "import_timor": "timor",
    "add_import_parser": "timor",
    "cmd_import": "timor",
    "MESH_PAD": "timor",
    "PLACEHOLDER_MASS": "timor",
}


def __getattr__(name: str):
    """Names of the submodules in _LAZY load on first use."""
    if name in _LAZY:
        return getattr(importlib.import_module(f"{__name__}.{_LAZY[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
