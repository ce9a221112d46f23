"""Designs to MuJoCo: MJCF / URDF assembly, compiled chains, export and rendering."""

from modarm_jax.compiler.api import design_chain, export_mjcf, export_urdf, forward_kinematics
from modarm_jax.compiler.mjcf import (
    PlacedDesign,
    assemble,
    chain_from_model,
    compile_chain,
    design_mjcf,
    mjx_tool_pose,
    module_mjcf,
    template_mjcf,
    template_mjx_model,
    write_mjcf,
    write_urdf,
)
from modarm_jax.compiler.render import (
    RenderInfo,
    gl_backends,
    render_targets,
    scene_mjcf,
    write_png,
)

__all__ = [
    "design_chain",
    "forward_kinematics",
    "export_mjcf",
    "export_urdf",
    "assemble",
    "PlacedDesign",
    "module_mjcf",
    "design_mjcf",
    "template_mjcf",
    "compile_chain",
    "chain_from_model",
    "write_mjcf",
    "write_urdf",
    "template_mjx_model",
    "mjx_tool_pose",
    "RenderInfo",
    "render_targets",
    "scene_mjcf",
    "gl_backends",
    "write_png",
]
