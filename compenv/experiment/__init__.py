"""Experiments: agents x seeds x test tasks, each job one run of an agent's own command line, on Ray.

- :mod:`compenv.experiment.spec`: reading an experiment file whole (finding one by name, checks);
- :mod:`compenv.experiment.schema`: the file's keys, each value's check, what a checked file holds;
- :mod:`compenv.experiment.drivers`: the agents' command lines (how each agent kind trains and
  adapts, and its own checks of a file);
- :mod:`compenv.experiment.jobs`: one job (its config digest, folder, attempts, resume, ``DONE``);
- :mod:`compenv.experiment.runner`: the fan-out on Ray (local or ``--address``), retries, skips;
- :mod:`compenv.experiment.outputs`: merged reports, figures, tables and the index of the results.

The suite never imports an agent: a job runs ``python -m agents.<kind>.cli`` as a subprocess.
"""
