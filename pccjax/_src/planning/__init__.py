"""Constrained inverse kinematics, trajectories, workspaces."""
