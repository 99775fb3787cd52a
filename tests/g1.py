"""The Unitree G1 (example-robot-data's g1_description), the third tested robot, from the installed package."""

from engine.robots.registry import example_robot_data_dir

G1_URDF = example_robot_data_dir() / "robots" / "g1_description" / "urdf" / "g1_29dof_rev_1_0.urdf"
