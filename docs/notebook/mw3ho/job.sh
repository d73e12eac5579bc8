#!/usr/bin/env bash
# one run of the three-task held-out test (2026-12-25-metaworld-three-tasks-heldout.md): AGENT SEED.
# The tuning run's job script with this test's queue folder and frozen worktree.
Q=/work/scratch/s15/mw3ho W=/work/scratch/s15/wt exec bash "$(dirname "$0")/../mw3/job.sh" "$@"
