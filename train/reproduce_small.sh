#!/usr/bin/env bash
# Reproduces weights/duethoi-small.safetensors from a fresh clone (docs/model-card.md): builds the
# engine, makes the dataset from its recorded seed and size, trains the five stages with the
# shipped schedule and exports the whole model. Stage by stage, resumable: a run killed at any
# point continues where its last checkpoint left it when the script runs again (finished stages
# are kept in RUN/weights/). ContactVAE + ArtPlanner and ManiVAE train side by side (one thread
# each, the two cores); DualFormer and ProxiRefine then run alone on two threads.
#
#   train/reproduce_small.sh                 # DATA=/tmp/duethoi-ds3000 RUN=runs/small
#   DATA=/work/data/ds3000 RUN=runs/small train/reproduce_small.sh
#   EXPORT=weights/duethoi-small.safetensors train/reproduce_small.sh   # replace the shipped file
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$(pwd)
DATA=${DATA:-/tmp/duethoi-ds3000}
RUN=${RUN:-runs/small}
EXPORT=${EXPORT:-$RUN/duethoi-small.safetensors}
MINUTES=${MINUTES:-600}   # per invocation; a stage that runs out checkpoints and the script stops

# The dataset: recorded seed and size.
SEQUENCES=3000
SEED=7
# The schedule (steps per stage; batch, learning rate and warmup are train.py's DEFAULTS).
CONTACT_STEPS=800
MANI_STEPS=1500
ART_STEPS=250
DUAL_STEPS=2100
DUAL_WARMUP=200
# DualFormer was then extended from its step-2100 checkpoint to 4000 steps at half the peak
# learning rate (a finished stage asked for more steps resumes; docs/model-card.md).
DUAL_EXTENDED_STEPS=4000
DUAL_EXTENDED_LR=1.5e-4
REFINE_STEPS=600
REFINE_TRAIN=400  # ProxiRefine's inputs: DualFormer's samples of the first N training sequences
REFINE_VAL=80

[ -n "${NO_BUILD:-}" ] || cargo build --release   # NO_BUILD=1: use the binary that is there
if [ ! -f "$DATA/index.json" ]; then
    ./target/release/duethoi synth --out "$DATA" --sequences "$SEQUENCES" --seed "$SEED"
fi

cd train
T=(python3 -m duethoi_train.train --data "$DATA" --out "$ROOT/$RUN" --minutes "$MINUTES")
(
    "${T[@]}" --stage contact --steps "$CONTACT_STEPS"
    "${T[@]}" --stage art --steps "$ART_STEPS"
) &
first=$!
"${T[@]}" --stage mani --steps "$MANI_STEPS"
wait "$first"
"${T[@]}" --stage dual --steps "$DUAL_STEPS" --warmup "$DUAL_WARMUP" --compile --threads 2
"${T[@]}" --stage dual --steps "$DUAL_EXTENDED_STEPS" --warmup "$DUAL_WARMUP" --lr "$DUAL_EXTENDED_LR" \
    --compile --threads 2
"${T[@]}" --threads 2 --stage refine --steps "$REFINE_STEPS" --limit-train "$REFINE_TRAIN" --limit-val "$REFINE_VAL"
"${T[@]}" --stage export --export "$ROOT/$EXPORT"
