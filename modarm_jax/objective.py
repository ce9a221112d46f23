"""The paper's design objective and its constants, defined once.

A design C (a serial chain of at most NMAX modules) is scored on a task T by

    F(C, T) = REACH_REWARD * reach(C, T) - W_J * N_J(C) - W_M * M(C)

where reach = 1 when the IK meets the task's position and direction tolerances inside the joint
limits without a collision, N_J is the number of actuated joints and M the mass [kg]. Design
search maximises sum_T F(C, T); the RL environment pays F when the end-effector is added and
FAIL_REWARD when NMAX modules are placed without one.
"""

from __future__ import annotations

__all__ = ["NMAX", "W_J", "W_M", "REACH_REWARD", "FAIL_REWARD", "design_cost"]

NMAX = 15  # paper: maximum number of modules in a design (also the default number of joint slots)
W_J = 0.1  # paper Table 4: weight of the number of actuated joints [1/joint]
W_M = 0.1  # paper Table 4: weight of the total mass [1/kg]
REACH_REWARD = 10.0  # paper: reward of a reached task
FAIL_REWARD = -1.0  # paper: reward of NMAX modules without an end-effector


def design_cost(num_joints, mass, w_j=W_J, w_m=W_M):
    """W_J * N_J + W_M * M [reward units] of designs with num_joints joints and mass [kg]
    (numpy or JAX arrays, any shape; jittable)."""
    return w_j * num_joints + w_m * mass
