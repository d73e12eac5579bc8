"""The environments of the suite: the Meta-World wrapper (CompMW), its rendering, vector envs
over tasks, and CompSynth, the paper's synthetic process (public names in :mod:`compenv.synthetic`)."""
