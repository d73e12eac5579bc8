"""Experiments: agents x seeds x test tasks, each job one run of an agent's own command line, on Ray.

- :mod:`compenv.experiment.spec`: the experiment file (schema, validation, finding one by name)
  and the agents' command lines (which CLI trains and adapts each agent kind);
- :mod:`compenv.experiment.jobs`: one job (its config digest, folder, attempts, resume, ``DONE``);
- :mod:`compenv.experiment.runner`: the fan-out on Ray (local or ``--address``), retries, skips;
- :mod:`compenv.experiment.outputs`: merged reports, figures, tables and the index of the results.

The suite never imports an agent: a job runs ``python -m agents.<kind>.cli`` as a subprocess.
"""
