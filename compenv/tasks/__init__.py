"""The task data: the catalog of tasks with their language tokens, and the train/test splits."""
