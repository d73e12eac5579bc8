# The CompSynth catalog: the 27 tasks of the WM3C paper's numerical simulation (appendix
# "Numerical Simulation"), one per combination of the values of three language components.
#
# components: l1, l2 and l3 each take 3 values; l_i controls the latent component c_i (2 dims) of
#   compenv.synthetic's process. A token's id is its position in the list (here, its value).
# tasks: named synth-<l1><l2><l3> (synth-012 is the paper's (0, 1, 2)). All 27 share one world
#   (one process_seed) and differ only in their tokens.
family: synthetic
env_namespace: CompSynth
components:
  l1: ["0", "1", "2"]
  l2: ["0", "1", "2"]
  l3: ["0", "1", "2"]
tasks:
  synth-000: {l1: "0", l2: "0", l3: "0", description: "The synthetic process under tokens l1=0, l2=0, l3=0."}
  synth-001: {l1: "0", l2: "0", l3: "1", description: "The synthetic process under tokens l1=0, l2=0, l3=1."}
  synth-002: {l1: "0", l2: "0", l3: "2", description: "The synthetic process under tokens l1=0, l2=0, l3=2."}
  synth-010: {l1: "0", l2: "1", l3: "0", description: "The synthetic process under tokens l1=0, l2=1, l3=0."}
  synth-011: {l1: "0", l2: "1", l3: "1", description: "The synthetic process under tokens l1=0, l2=1, l3=1."}
  synth-012: {l1: "0", l2: "1", l3: "2", description: "The synthetic process under tokens l1=0, l2=1, l3=2."}
  synth-020: {l1: "0", l2: "2", l3: "0", description: "The synthetic process under tokens l1=0, l2=2, l3=0."}
  synth-021: {l1: "0", l2: "2", l3: "1", description: "The synthetic process under tokens l1=0, l2=2, l3=1."}
  synth-022: {l1: "0", l2: "2", l3: "2", description: "The synthetic process under tokens l1=0, l2=2, l3=2."}
  synth-100: {l1: "1", l2: "0", l3: "0", description: "The synthetic process under tokens l1=1, l2=0, l3=0."}
  synth-101: {l1: "1", l2: "0", l3: "1", description: "The synthetic process under tokens l1=1, l2=0, l3=1."}
  synth-102: {l1: "1", l2: "0", l3: "2", description: "The synthetic process under tokens l1=1, l2=0, l3=2."}
  synth-110: {l1: "1", l2: "1", l3: "0", description: "The synthetic process under tokens l1=1, l2=1, l3=0."}
  synth-111: {l1: "1", l2: "1", l3: "1", description: "The synthetic process under tokens l1=1, l2=1, l3=1."}
  synth-112: {l1: "1", l2: "1", l3: "2", description: "The synthetic process under tokens l1=1, l2=1, l3=2."}
  synth-120: {l1: "1", l2: "2", l3: "0", description: "The synthetic process under tokens l1=1, l2=2, l3=0."}
  synth-121: {l1: "1", l2: "2", l3: "1", description: "The synthetic process under tokens l1=1, l2=2, l3=1."}
  synth-122: {l1: "1", l2: "2", l3: "2", description: "The synthetic process under tokens l1=1, l2=2, l3=2."}
  synth-200: {l1: "2", l2: "0", l3: "0", description: "The synthetic process under tokens l1=2, l2=0, l3=0."}
  synth-201: {l1: "2", l2: "0", l3: "1", description: "The synthetic process under tokens l1=2, l2=0, l3=1."}
  synth-202: {l1: "2", l2: "0", l3: "2", description: "The synthetic process under tokens l1=2, l2=0, l3=2."}
  synth-210: {l1: "2", l2: "1", l3: "0", description: "The synthetic process under tokens l1=2, l2=1, l3=0."}
  synth-211: {l1: "2", l2: "1", l3: "1", description: "The synthetic process under tokens l1=2, l2=1, l3=1."}
  synth-212: {l1: "2", l2: "1", l3: "2", description: "The synthetic process under tokens l1=2, l2=1, l3=2."}
  synth-220: {l1: "2", l2: "2", l3: "0", description: "The synthetic process under tokens l1=2, l2=2, l3=0."}
  synth-221: {l1: "2", l2: "2", l3: "1", description: "The synthetic process under tokens l1=2, l2=2, l3=1."}
  synth-222: {l1: "2", l2: "2", l3: "2", description: "The synthetic process under tokens l1=2, l2=2, l3=2."}
