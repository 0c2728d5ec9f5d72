"""The commands that drive a simulated run: ``formation-run`` (:mod:`~sim_world.cli.run`, with
the node specifications :mod:`~sim_world.cli.launch_specs` shared with the launch file, the
process group :mod:`~sim_world.cli.processes` and the report :mod:`~sim_world.cli.run_report`),
``formation-replay`` with ``--rerun`` (:mod:`~sim_world.cli.replay`) and ``formation-mc``
(:mod:`~sim_world.cli.mc`)."""
