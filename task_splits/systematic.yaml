# A split over all 50 Meta-World v3 tasks, designed for systematic generalization: every token of
# every recombination test task appears in at least two training tasks, and every token
# combination of a recombination test task is absent from training (all tasks sharing it are held
# out together: pick-place, pick-place-wall and pick-out-of-hole are all (pick-place, puck)).
# Two further test tasks carry exactly one novel token each.
name: systematic
family: metaworld
description: >-
  All 50 Meta-World v3 tasks: 41 train, 7 recombination tests whose tokens each appear in at
  least two train tasks, and 2 tests with exactly one novel token (object lever, verb unplug).
train:
  - box-close
  - bin-picking
  - basketball
  - soccer
  - button-press
  - coffee-pull
  - dial-turn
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
  - faucet-close
  - coffee-push
  - drawer-close
  - window-open
  - handle-press-side
  - coffee-button
  - assembly
  - button-press-topdown
  - button-press-topdown-wall
  - button-press-wall
  - disassemble
  - hammer
  - hand-insert
  - handle-pull-side
  - peg-insert-side
  - plate-slide-back-side
  - plate-slide-side
  - push-wall
  - reach
  - reach-wall
  - shelf-place
  - stick-pull
  - stick-push
  - sweep-into
test:
  - {task: door-open, kind: recombination}
  - {task: door-close, kind: recombination}
  - {task: handle-press, kind: recombination}
  - {task: plate-slide, kind: recombination}
  - {task: pick-place, kind: recombination}
  - {task: pick-place-wall, kind: recombination}
  - {task: pick-out-of-hole, kind: recombination}
  - {task: lever-pull, kind: novel, novel: {object: lever}}
  - {task: peg-unplug-side, kind: novel, novel: {verb: unplug}}
