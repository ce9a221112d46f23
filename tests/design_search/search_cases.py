"""Shared settings of the design-search tests: the tolerances of the two tasks taken from the
forward kinematics of the known design of the tiny library (see conftest.py)."""

EPS_P, EPS_N = 0.05, 0.1
