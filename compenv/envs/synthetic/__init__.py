"""CompSynth's code, one module per part: :mod:`~compenv.envs.synthetic.config` (constants and
:class:`~compenv.envs.synthetic.config.SynthConfig`), :mod:`~compenv.envs.synthetic.process` (the
sampled process), :mod:`~compenv.envs.synthetic.assumption5` (its check),
:mod:`~compenv.envs.synthetic.env` (one task as a Gymnasium env) and
:mod:`~compenv.envs.synthetic.rollouts` (batch episodes). Their public names are gathered in
:mod:`compenv.synthetic`.
"""
