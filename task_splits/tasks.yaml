# The CompMW catalog: every Meta-World v3 task with its language tokens.
#
# components: the language components of this family, each with an ordered vocabulary. A token's
#   integer id is its position in that list, so ids are stable: new tokens go at the end.
# tasks: one entry per task. `metaworld` is the Meta-World environment name; one token per
#   component; `description` is one sentence of ours, checked against the env's success condition.
#
# Objects are named as the paper names them: the 4 cm block of push-back and sweep is a "puck", so
# the same block is a puck in sweep-into and hand-insert too (whose success tracks the block going
# into the hole, not the hand).
#
# The 27 tasks of the WM3C paper's split (appendix table "Task descriptions in Meta-World training
# and test sets") carry exactly the paper's (verb, object) pairs. The other 23 reuse that
# vocabulary wherever the motion is the same; a "-side" / "-topdown" verb marks the same motion
# from another approach direction, as the paper's own press-side does.
family: metaworld
env_namespace: CompMW
components:
  verb:
    - pick-place
    - push
    - press
    - pull
    - open
    - close
    - lock
    - unlock
    - retrieve
    - sweep
    - press-side
    - press-topdown
    - pull-side
    - push-side
    - retrieve-side
    - insert
    - insert-side
    - unplug
    - hammer
    - reach
  object:
    - cover
    - bin
    - basketball
    - soccer
    - button
    - mug
    - dial
    - door
    - faucet
    - handle
    - puck
    - plate
    - window
    - drawer
    - coffee-button
    - nut
    - nail
    - lever
    - peg
    - shelf
    - stick
    - goal

tasks:
  # --- the paper's 18 training tasks ---
  box-close:
    metaworld: box-close-v3
    verb: pick-place
    object: cover
    description: "Grasp the lid's handle, carry the lid away from the robot and set it down on top of the box."
  bin-picking:
    metaworld: bin-picking-v3
    verb: pick-place
    object: bin
    description: "Pick the block out of the left bin, carry it right and drop it into the right-hand bin."
  basketball:
    metaworld: basketball-v3
    verb: pick-place
    object: basketball
    description: "Grasp the basketball, lift it and hold it about 5 cm above the basket's hoop goal point."
  soccer:
    metaworld: soccer-v3
    verb: push
    object: soccer
    description: "Push the soccer ball away from the robot (+y) into the goal."
  button-press:
    metaworld: button-press-v3
    verb: press
    object: button
    description: "Push the robot-facing button horizontally away from the robot (+y) until it is pressed in about 7.5 cm."
  coffee-pull:
    metaworld: coffee-pull-v3
    verb: pull
    object: mug
    description: "Grasp the mug under the coffee machine and pull it toward the robot (-y) to the goal spot."
  dial-turn:
    metaworld: dial-turn-v3
    verb: open
    object: dial
    description: "Turn the dial knob at least about 80 degrees from where it starts, in either direction (the scripted expert turns it clockwise seen from above)."
  door-close:
    metaworld: door-close-v3
    verb: close
    object: door
    description: "Push the open door shut, swinging it counter-clockwise seen from above about 90 degrees until the handle reaches its closed position."
  door-lock:
    metaworld: door-lock-v3
    verb: lock
    object: door
    description: "Push the door's lock lever down, rotating it from horizontal (pointing right) to about 70-90 degrees downward."
  door-unlock:
    metaworld: door-unlock-v3
    verb: unlock
    object: door
    description: "Push the door's lock lever back up from pointing down to nearly horizontal, pointing right (+x)."
  faucet-open:
    metaworld: faucet-open-v3
    verb: open
    object: faucet
    description: "Rotate the faucet handle counter-clockwise seen from above about 80-90 degrees so it swings from pointing at the robot to pointing right (+x)."
  handle-pull:
    metaworld: handle-pull-v3
    verb: pull
    object: handle
    description: "Grasp the robot-facing handle, which starts pressed down, and pull it up (+z) at least about 6 cm."
  push-back:
    metaworld: push-back-v3
    verb: push
    object: puck
    description: "Move the block toward the robot (-y) along the table to the goal; despite the name, the motion is back toward the robot."
  push:
    metaworld: push-v3
    verb: push
    object: puck
    description: "Push the puck away from the robot (+y) along the table to the goal."
  plate-slide-back:
    metaworld: plate-slide-back-v3
    verb: retrieve
    object: plate
    description: "Slide the plate out of the far cabinet toward the robot (-y) to the goal."
  sweep:
    metaworld: sweep-v3
    verb: sweep
    object: puck
    description: "Sweep the block rightward (+x) across the table to x = 0.5, keeping its y."
  window-close:
    metaworld: window-close-v3
    verb: close
    object: window
    description: "Slide the open window pane leftward (-x) about 16-20 cm until it is nearly shut."
  drawer-open:
    metaworld: drawer-open-v3
    verb: open
    object: drawer
    description: "Grasp the drawer handle and pull the drawer toward the robot (-y) until it is fully open, about 17-20 cm."
  # --- the paper's 9 test tasks ---
  faucet-close:
    metaworld: faucet-close-v3
    verb: close
    object: faucet
    description: "Rotate the faucet handle clockwise seen from above about 75-90 degrees so it swings from pointing at the robot to pointing left (-x)."
  coffee-push:
    metaworld: coffee-push-v3
    verb: push
    object: mug
    description: "Grasp or push the mug away from the robot (+y) until it sits under the coffee machine's spout."
  handle-press:
    metaworld: handle-press-v3
    verb: press
    object: handle
    description: "Press the robot-facing handle straight down (-z) about 8-11 cm, but not much further."
  drawer-close:
    metaworld: drawer-close-v3
    verb: close
    object: drawer
    description: "Push the pulled-out drawer away from the robot (+y) until it is within about 4 cm of fully closed."
  window-open:
    metaworld: window-open-v3
    verb: open
    object: window
    description: "Slide the window pane rightward (+x) by its full travel of about 20 cm to open it."
  door-open:
    metaworld: door-open-v3
    verb: open
    object: door
    description: "Grab the door handle and pull the door open toward the robot, swinging it clockwise seen from above about 80-100 degrees."
  plate-slide:
    metaworld: plate-slide-v3
    verb: push
    object: plate
    description: "Slide the plate away from the robot (+y) into the cabinet on the far side."
  handle-press-side:
    metaworld: handle-press-side-v3
    verb: press-side
    object: handle
    description: "Press the sideways handle straight down (-z) about 8-11 cm, but not much further."
  coffee-button:
    metaworld: coffee-button-v3
    verb: press
    object: coffee-button
    description: "Press the button on the front of the coffee machine away from the robot (+y) by one to five centimetres."
  # --- the other 23 Meta-World v3 tasks ---
  assembly:
    metaworld: assembly-v3
    verb: pick-place
    object: nut
    description: "Grasp the nut by its handle, carry it to the peg and lower it so its ring slides down around the peg."
  button-press-topdown:
    metaworld: button-press-topdown-v3
    verb: press-topdown
    object: button
    description: "Press the button on top of the button box straight down (-z) until it is pushed in about 7 cm."
  button-press-topdown-wall:
    metaworld: button-press-topdown-wall-v3
    verb: press-topdown
    object: button
    description: "Reach past the wall and press the button straight down (-z) from above until it is pushed in about 7 cm."
  button-press-wall:
    metaworld: button-press-wall-v3
    verb: press
    object: button
    description: "Reach around the wall and push the robot-facing button away from the robot (+y) until it is pressed in."
  disassemble:
    metaworld: disassemble-v3
    verb: pull
    object: nut
    description: "Grasp the nut's handle and lift the nut straight up off the peg, at least 15 cm above where it started."
  hammer:
    metaworld: hammer-v3
    verb: hammer
    object: nail
    description: "Pick up the hammer and hit the nail, driving it at least 9 cm into the box (+y, away from the robot)."
  hand-insert:
    metaworld: hand-insert-v3
    verb: insert
    object: puck
    description: "Push the block across the table into the hole at the far side, sinking it below the table surface; the gripper itself need not go in."
  handle-pull-side:
    metaworld: handle-pull-side-v3
    verb: pull-side
    object: handle
    description: "Grasp the sideways handle, which starts pressed down, and pull it up (+z) at least about 6 cm."
  lever-pull:
    metaworld: lever-pull-v3
    verb: pull
    object: lever
    description: "Lift the lever from horizontal (pointing toward the robot) up to vertical, rotating it 90 degrees about the x-axis."
  peg-insert-side:
    metaworld: peg-insert-side-v3
    verb: insert-side
    object: peg
    description: "Grasp the peg, carry it left (-x) and push its head into the hole in the side of the box."
  peg-unplug-side:
    metaworld: peg-unplug-side-v3
    verb: unplug
    object: peg
    description: "Grasp the plug in the box's side socket and pull it out to the right (+x)."
  pick-out-of-hole:
    metaworld: pick-out-of-hole-v3
    verb: pick-place
    object: puck
    description: "Grasp the peg-like cylinder in the table hole, lift it out and carry it up toward the robot to the goal."
  pick-place:
    metaworld: pick-place-v3
    verb: pick-place
    object: puck
    description: "Pick up the puck and carry it to the goal point in the air, away from the robot."
  pick-place-wall:
    metaworld: pick-place-wall-v3
    verb: pick-place
    object: puck
    description: "Pick up the puck, lift it over the low wall and place it at the goal point beyond it."
  plate-slide-back-side:
    metaworld: plate-slide-back-side-v3
    verb: retrieve-side
    object: plate
    description: "Slide the plate out of the cabinet on the left, rightward (+x) along the table to the goal."
  plate-slide-side:
    metaworld: plate-slide-side-v3
    verb: push-side
    object: plate
    description: "Slide the plate leftward (-x) along the table into the cabinet on the left."
  push-wall:
    metaworld: push-wall-v3
    verb: push
    object: puck
    description: "Push the puck around the low wall, away from the robot (+y), to the goal behind it."
  reach:
    metaworld: reach-v3
    verb: reach
    object: goal
    description: "Move the gripper to the goal point in the air; the puck on the table plays no part."
  reach-wall:
    metaworld: reach-wall-v3
    verb: reach
    object: goal
    description: "Move the gripper over or around the low wall to the goal point beyond it."
  shelf-place:
    metaworld: shelf-place-v3
    verb: pick-place
    object: shelf
    description: "Pick up the block and place it on the shelf, about 30 cm up, on the far side."
  stick-pull:
    metaworld: stick-pull-v3
    verb: pull
    object: stick
    description: "Grasp the stick, hook it into the thermos handle and drag the thermos right (+x) and toward the robot (-y)."
  stick-push:
    metaworld: stick-push-v3
    verb: push
    object: stick
    description: "Grasp the stick, lift it, and use it to push the thermos right (+x) toward the goal."
  sweep-into:
    metaworld: sweep-into-v3
    verb: sweep
    object: puck
    description: "Slide the block across the table, away from the robot, into the hole at the far side."
