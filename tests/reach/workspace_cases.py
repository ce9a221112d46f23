"""Shared settings of the workspace-map tests: the demo arm, one small IK program (chunk 64,
4 restarts x 48 iterations, the same program for both stages) and one obstacle cube."""

from modarm_jax.ik import IKConfig

DEMO = ["base_pedestal", "shoulder", "elbow", "link_500", "elbow", "link_350", "wrist", "elbow",
        "gripper"]  # fmt: skip
CFG = IKConfig(
    restarts=4,
    iterations=48,
    stage2_restarts=4,
    stage2_iterations=48,
    self_collision=False,
    torques=False,
)  # the paper's acceptance: the IK on FK targets
CHUNK = 64
CUBE = [[0.625, 0.625, 0.375]]  # one 0.25 m obstacle cube (as in demo_tasks.json)
