#!/usr/bin/env bash
# Train and ship library experts one after another, each warm-started from the walk expert.
#
#   scripts/train_experts.sh MINUTES CLIP [CLIP ...]
#
# Each clip trains for MINUTES of wall time in runs/CLIP (rerunning resumes the run there),
# then scripts/ship_expert.py evaluates it over 100 episodes and writes checkpoints/experts/CLIP.*.
set -euo pipefail
cd "$(dirname "$0")/.."
minutes=$1; shift
py=${PYTHON:-.venv/bin/python}
for clip in "$@"; do
  if [ -f "runs/$clip/checkpoint.pt" ]; then
    start=(--resume)
  else
    start=(--init checkpoints/experts/walk.pt)
  fi
  "$py" -m pdp.cli train-expert --clips "$clip" --out "runs/$clip" "${start[@]}" \
      --max-minutes "$minutes" --quiet
  "$py" scripts/ship_expert.py "runs/$clip" "$clip" --episodes 100 \
      --note "Warm-started from checkpoints/experts/walk.pt"
done
