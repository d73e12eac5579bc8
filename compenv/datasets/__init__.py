"""Offline datasets in Minari's format: record a split's episodes with any agent, read them back.

``record(agent, split, out=DIR)`` (``compenv dataset record``) writes a Minari dataset whose steps
carry the task, its tokens and the success flag in ``infos``, pixels stored losslessly;
``load(DIR)`` returns Minari's ``MinariDataset``, ``episodes(dataset)`` its episodes with the task
and tokens decoded, ``summary(dataset)`` what ``compenv dataset load`` prints. See docs/datasets.md.
"""

from compenv.datasets.read import Episode, data_path, episodes, load, metadata, summary
from compenv.datasets.record import DATA_FORMAT, FORMAT_VERSION, OBS_MODES, DatasetError, record

__all__ = [
    "DATA_FORMAT",
    "FORMAT_VERSION",
    "OBS_MODES",
    "DatasetError",
    "Episode",
    "data_path",
    "episodes",
    "load",
    "metadata",
    "record",
    "summary",
]
