"""Measurement, one job a module: ``evaluation`` (entry points), ``loop`` (episodes), ``workers`` (the pool),
``agent_api`` (what an agent may offer), ``report``/``summary``/``stats``/``text`` (reports and their numbers),
``adaptation``, ``compare``, ``plots``, ``record_file`` (resumable evaluations) and ``identification``."""
