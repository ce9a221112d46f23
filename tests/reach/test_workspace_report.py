"""Workspace map pictures: the obstacle squares drawn in a z band."""

from __future__ import annotations

from reach.workspace_cases import CUBE

from modarm_jax.reach import obstacle_boxes, workspace_report


def test_obstacle_squares():
    cube = obstacle_boxes(CUBE)
    assert workspace_report.slice_boxes(cube, 0.25, 0.5) == [(0.5, 0.5, 0.75, 0.75)]
    assert workspace_report.slice_boxes(cube, 0.5, 0.75) == []  # touching is not intersecting
