"""Drawer-open in a three-task run's replay, by tenths of the run's drawer-open episodes in the order
they were collected: the mean return, the TCP's closest approach to the handle, how far the drawer
was pulled open, and the share of episodes in which the handle came within 3 cm of its goal
(Meta-World's success test for the task). Read from the state observations: obs[0:3] is the TCP,
obs[4:7] the handle, obs[36:39] the goal.

    python drawer.py wm3c RUN_FOLDER [TASK_INDEX]     # WM3C: RUN_FOLDER/replay/*.npz, one episode a file
    python drawer.py mtsac RUN_FOLDER [TASK_INDEX]    # MT-SAC: RUN_FOLDER/replay.npz, one column an env

TASK_INDEX is drawer-open's place in the run's task list (2 for button-press,door-close,drawer-open).
"""

import glob
import sys

import numpy as np

EPISODE = 250  # agent steps an episode (500 simulator steps, action repeat 2)


def wm3c_episodes(run, task):
    for f in sorted(glob.glob(run + "/replay/*.npz")):
        d = np.load(f)
        if int(d["task"]) == task:
            yield d["obs"], d["reward"]


def mtsac_episodes(run, task):
    d = np.load(run + "/replay.npz")
    if bool(d["full"]):
        sys.exit("the MT-SAC buffer has wrapped: its episodes are no longer in collection order")
    pos = int(d["pos"])
    obs, rew = d["observations"][:pos, task], d["rewards"][:pos, task]
    for start in range(0, pos - EPISODE + 1, EPISODE):
        yield obs[start : start + EPISODE], rew[start : start + EPISODE]


def measures(obs, rew):
    tcp, handle, goal = obs[:, 0:3], obs[:, 4:7], obs[:, 36:39]
    return (
        float(rew.sum()),
        float(np.linalg.norm(handle - tcp, axis=1).min()),
        float((handle[0, 1] - handle[:, 1]).max()),
        float(np.linalg.norm(handle - goal, axis=1).min() <= 0.03),
    )


def main(argv):
    kind, run = argv[0], argv[1]
    task = int(argv[2]) if len(argv) > 2 else 2
    source = {"wm3c": wm3c_episodes, "mtsac": mtsac_episodes}[kind]
    rows = np.array([measures(o, r) for o, r in source(run, task)])
    print(f"{run}: {len(rows)} drawer-open episodes")
    print("episodes,mean_return,closest_tcp_to_handle_m,max_opening_m,success_share")
    for part in np.array_split(np.arange(len(rows)), 10):
        m = rows[part].mean(0)
        print(f"{part[0] + 1}-{part[-1] + 1},{m[0]:.0f},{m[1]:.3f},{m[2]:.3f},{m[3]:.2f}")


if __name__ == "__main__":
    main(sys.argv[1:])
