# The WM3C paper's Meta-World split: appendix table "Task descriptions in Meta-World training and
# test sets" of "Modeling Unseen Environments with Language-guided Composable Causal Components in
# Reinforcement Learning". 18 train tasks; 9 test tasks, 7 recombinations of seen verb and object
# tokens and 2 with one novel token.
name: wm3c
family: metaworld
description: >-
  The WM3C paper's split: 18 training tasks, 7 recombination test tasks and 2 test tasks with a
  novel token (the verb press-side, the object coffee-button).
train:
  - box-close
  - bin-picking
  - basketball
  - soccer
  - button-press
  - coffee-pull
  - dial-turn
  - door-close
  - door-lock
  - door-unlock
  - faucet-open
  - handle-pull
  - push-back
  - push
  - plate-slide-back
  - sweep
  - window-close
  - drawer-open
test:
  - {task: faucet-close, kind: recombination}
  - {task: coffee-push, kind: recombination}
  - {task: handle-press, kind: recombination}
  - {task: drawer-close, kind: recombination}
  - {task: window-open, kind: recombination}
  - {task: door-open, kind: recombination}
  - {task: plate-slide, kind: recombination}
  - {task: handle-press-side, kind: novel, novel: {verb: press-side}}
  - {task: coffee-button, kind: novel, novel: {object: coffee-button}}
