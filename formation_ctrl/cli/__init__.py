"""The vehicle side's commands: ``formation-eval`` (:mod:`~formation_ctrl.cli.evaluate`) and the
plain replay of a bag (:mod:`~formation_ctrl.cli.replay`). The commands that drive a simulated
run are :mod:`sim_world.cli`."""
