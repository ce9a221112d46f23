"""MuJoCo, imported once with its warnings routed to the logger "modarm_jax.mujoco" (printed
on stderr unless the application configures logging), instead of MuJoCo's default: a line on
stdout and a MUJOCO_LOG.TXT file appended in the working folder."""

from __future__ import annotations

import logging

import mujoco

__all__ = ["mujoco", "LOGGER"]

LOGGER = logging.getLogger("modarm_jax.mujoco")


def _warning(message: str) -> None:
    LOGGER.warning("MuJoCo: %s", str(message).strip())


mujoco.set_mju_user_warning(_warning)
