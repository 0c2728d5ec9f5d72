"""sim_world: vehicle models, scenarios and the simulated-world node of formation_ctrl.

Everything here except ``sim_world.world_node`` is ROS-free.
"""
