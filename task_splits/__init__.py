"""Data only: the task catalog (``tasks.yaml``) and the split files, shipped as package data.

Nothing here imports code; :mod:`compenv.tasks.catalog` and :mod:`compenv.tasks.splits` load and validate it.
"""
