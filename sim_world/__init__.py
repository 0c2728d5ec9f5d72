"""sim_world: the simulation side of formation_ctrl.

World models, leader models, sensors, each scheme's world side (``sim_world/schemes/<name>/``:
world builder, Monte-Carlo perturbations, studies, scenarios), the offline simulator, the re-run
of a bag, Monte-Carlo, the world and virtual-leader nodes and the commands that drive a simulated
run (``formation-run``, ``formation-replay --rerun``, ``formation-mc``). It uses the vehicle side
(``formation_ctrl``), which never imports it. Everything here except the nodes
(``world_node``, ``virtual_leaders_node``) and the pytest plugin is ROS-free.
"""
