"""Designs to MuJoCo: MJCF / URDF assembly, compiled chains, export and rendering."""

from modarm_jax.compiler.export import design_chain, export_mjcf, export_urdf, forward_kinematics
from modarm_jax.compiler.mjcf import design_mjcf, module_mjcf, write_mjcf
from modarm_jax.compiler.placement import PlacedDesign, assemble
from modarm_jax.compiler.render import (
    RenderInfo,
    gl_backends,
    render_targets,
    scene_mjcf,
    write_png,
)
from modarm_jax.compiler.template import (
    chain_from_model,
    compile_chain,
    mjx_tool_pose,
    template_mjcf,
    template_mjx_model,
)
from modarm_jax.compiler.urdf_export import urdf_string, write_urdf

__all__ = [
    "design_chain",
    "forward_kinematics",
    "export_mjcf",
    "export_urdf",
    "module_mjcf",
    "design_mjcf",
    "write_mjcf",
    "assemble",
    "PlacedDesign",
    "RenderInfo",
    "render_targets",
    "scene_mjcf",
    "gl_backends",
    "write_png",
    "template_mjcf",
    "compile_chain",
    "chain_from_model",
    "template_mjx_model",
    "mjx_tool_pose",
    "urdf_string",
    "write_urdf",
]
