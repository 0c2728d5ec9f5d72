"""``formation-bench``: every registered scheme on one suite of cases, in one report.

* :mod:`~sim_world.bench.declaration`: what a scheme's world side declares it can run
  (``WorldSide.bench``, a :class:`~sim_world.bench.declaration.BenchDeclaration`).
* :mod:`~sim_world.bench.suite`: the suite files (``suites/standard.yaml``, ``suites/quick.yaml``
  or a user's copy): sections, cases, disturbances, windows, gates.
* :mod:`~sim_world.bench.cases`: one run of a case (scheme, preset, seed) offline, its
  disturbance applied through the simulator's own mechanisms (Monte-Carlo measurement noise and
  delay, the link model, outages, runtime parameter updates).
* :mod:`~sim_world.bench.cell_metrics`: the metrics of a run through the one evaluation
  (:func:`formation_ctrl.evaluation.report.evaluate_run`).
* :mod:`~sim_world.bench.runner`: the plan (which scheme runs which case), runs in this process
  or on the Dask cluster of ``formation-mc``, aggregation over seeds.
* :mod:`~sim_world.bench.report` / :mod:`~sim_world.bench.figures` /
  :mod:`~sim_world.bench.compare`: ``report.md``, ``report.json``, figures, ``--compare``.
"""
