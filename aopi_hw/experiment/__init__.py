"""The paper's experiment on the emulated robot (issue 9).

- :mod:`aopi_hw.experiment.advisor`: the synthetic advisor (sees only what the advising
  terminal shows; the nine operators through the advising core);
- :mod:`aopi_hw.experiment.protocol`: baseline, practice and test sets, the three
  improvement strategies with intermediate evaluations, deterministic from a seed;
- :mod:`aopi_hw.experiment.sweep`: a seed's baseline and strategy chains as tasks, run in
  this process or on a dask.distributed cluster, their datasets returned to the caller;
- :mod:`aopi_hw.experiment.report`: results.json, Figs. 5-8 (PNG) and report.md.

``aopi experiment`` (:mod:`aopi_hw.cli.experiment`) runs the seeds in this process, on worker
processes of this machine or on a dask.distributed cluster.
"""
