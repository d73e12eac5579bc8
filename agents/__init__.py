"""The agents measured on the suite (WM3C, its DreamerV3-like ablation, MT-SAC).

Layering rule (see DESIGN.md): an agent imports only the suite's public names (``compenv.make``,
``compenv.load_split``, ``compenv.make_split_vec``, ...) and ``agents.common``; ``compenv`` never
imports ``agents``. Empty until the agents land.
"""
