# The paper's CompSynth split (appendix "Numerical Simulation"): of the 27 token combinations,
# three are held out as recombination tests, and the other 24 train. The three test tasks form a
# Latin square: each value of each language component is held out exactly once, and every one of
# their token values appears in 8 train tasks.
name: synthetic
family: synthetic
description: >-
  CompSynth: 24 train tasks and 3 recombination test tasks (synth-012, synth-120, synth-201)
  whose every token value appears in training.
train:
  - synth-000
  - synth-001
  - synth-002
  - synth-010
  - synth-011
  - synth-020
  - synth-021
  - synth-022
  - synth-100
  - synth-101
  - synth-102
  - synth-110
  - synth-111
  - synth-112
  - synth-121
  - synth-122
  - synth-200
  - synth-202
  - synth-210
  - synth-211
  - synth-212
  - synth-220
  - synth-221
  - synth-222
test:
  - {task: synth-012, kind: recombination}
  - {task: synth-120, kind: recombination}
  - {task: synth-201, kind: recombination}
