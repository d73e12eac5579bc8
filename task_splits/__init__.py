"""Data only: the task catalog (``tasks.yaml``) and the split files, shipped as package data.

Nothing here imports code; :mod:`compenv.catalog` and :mod:`compenv.splits` load and validate it.
"""
