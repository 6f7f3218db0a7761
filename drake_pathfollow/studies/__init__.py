"""Studies: many runs of one base scenario with some fields changed, on Dask.

- :mod:`~drake_pathfollow.studies.spec`: the study spec (YAML) and its cases;
- :mod:`~drake_pathfollow.studies.engine`: ``RunStudy``, any picklable cases through any
  importable ``run_case`` on a Dask cluster, results cached per case;
- :mod:`~drake_pathfollow.studies.table`: the table (CSV, Markdown, JSON) and figures.

``drake_pathfollow.runs.sweep`` ties them to ``SimulateScenario`` (the ``sweep`` command).
Nothing is imported here, so the spec loads without Dask or matplotlib.
"""
