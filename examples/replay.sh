#!/usr/bin/env bash
# Replay the example case through the live monitor: examples/emboli.csv (600 bubbles over a
# 2-hour operation, in three bursts) at 30 times real time, so the whole case takes 4 minutes.
# Open http://127.0.0.1:8050/ while it runs (docs/monitor.md, "Replay a recorded case").
#
#   bash examples/replay.sh [JOURNAL.jsonl] [more options of embolus monitor]
#
# The journal (default replay-case.jsonl) keeps every detection given; running the same command
# again on the same journal resumes the replay where it stopped, counting nothing twice.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
journal="${1:-replay-case.jsonl}"
shift || true
exec embolus monitor --journal "$journal" --replay "$here/emboli.csv" --speed 30 --seed 2013 "$@"
