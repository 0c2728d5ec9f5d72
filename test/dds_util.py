"""The DDS helpers of the project's integration tests: they live in the package
(:mod:`sim_world.testing`, also offered to users); this module names them for the tests."""

from sim_world.testing import BIN, RosProbe, formation_run, private_env, read_bag, start_follower

__all__ = ["BIN", "RosProbe", "formation_run", "private_env", "read_bag", "start_follower"]
