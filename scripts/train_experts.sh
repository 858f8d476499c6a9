#!/usr/bin/env bash
# Train and ship library experts one after another, each warm-started from the walk expert.
#
#   scripts/train_experts.sh MINUTES CLIP [CLIP ...]
#   TRAIN_FLAGS="--gamma 0.99" scripts/train_experts.sh 60 spin    # flags for pdp train-expert
#
# Each clip trains for MINUTES of wall time in runs/CLIP (rerunning resumes the run there; on
# a fresh clone it starts from checkpoints/wip/CLIP.pt, an expert still in training that an
# earlier session committed, else from the shipped checkpoints/experts/CLIP.pt, else from walk), then
# scripts/ship_expert.py evaluates it over 100 episodes and writes checkpoints/experts/CLIP.*.
set -euo pipefail
cd "$(dirname "$0")/.."
minutes=$1; shift
py=${PYTHON:-.venv/bin/python}
for clip in "$@"; do
  if [ -f "runs/$clip/checkpoint.pt" ]; then
    start=(--resume)  # the run of an earlier sitting, exactly
  else
    init=checkpoints/experts/walk.pt
    [ -f "checkpoints/experts/$clip.pt" ] && init="checkpoints/experts/$clip.pt"  # shipped by an earlier session
    [ -f "checkpoints/wip/$clip.pt" ] && init="checkpoints/wip/$clip.pt"  # an earlier session's run, below the bar
    start=(--init "$init")
    mkdir -p "runs/$clip" && echo "$init" > "runs/$clip/origin.txt"
  fi
  # shellcheck disable=SC2086  # TRAIN_FLAGS splits into words on purpose
  "$py" -m pdp.cli train-expert --clips "$clip" --out "runs/$clip" "${start[@]}" \
      --max-minutes "$minutes" --quiet ${TRAIN_FLAGS:-}
  "$py" scripts/ship_expert.py "runs/$clip" "$clip" --episodes 100 \
      --note "This run warm-started from $(cat "runs/$clip/origin.txt" 2>/dev/null || echo walk.pt)"
done
