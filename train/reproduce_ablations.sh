#!/usr/bin/env bash
# Trains the paper's ablations for docs/results.md ("Ablations") at a reduced common budget:
# DualFormer for $STEPS steps in each of five models, beside a full model trained the same way.
# ContactVAE, ManiVAE, ArtPlanner and ProxiRefine are the shipped run's ($BASE, from
# train/reproduce_small.sh) in every model, except where an ablation changes what they see:
#   full        the full pipeline
#   flattened   DualFormer's two attentions over all N·S tokens (`dual.flattened`)
#   no_art      no ArtPlanner: DualFormer's reference is γ₁ in every frame
#   no_contact  no ContactVAE: ArtPlanner (retrained, the shipped 250 steps) and DualFormer read Ĉ = 0
#   no_refine   the full model's DualFormer with ProxiRefine left out (nothing to retrain)
# Resumable like reproduce_small.sh: run it again after a kill and it goes on where it stopped.
#
#   DATA=/work/data/ds3000 train/reproduce_ablations.sh      # BASE=runs/small OUT=runs/ablations
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$(pwd)
DATA=${DATA:-/tmp/duethoi-ds3000}
BASE=${BASE:-runs/small}
OUT=${OUT:-runs/ablations}
STEPS=${STEPS:-600}
WARMUP=${WARMUP:-100}
ART_STEPS=250
MINUTES=${MINUTES:-600}

for stage in contact mani art refine; do
    [ -f "$BASE/weights/$stage.safetensors" ] || { echo "error: no $BASE/weights/$stage.safetensors (run train/reproduce_small.sh first)" >&2; exit 1; }
done

cd train
T=(python3 -m duethoi_train.train --data "$DATA" --minutes "$MINUTES")
for model in full flattened no_art no_contact; do
    run="$ROOT/$OUT/$model"
    ablation=()
    [ "$model" = full ] || ablation=(--ablation "$model")
    shared=(mani refine)
    [ "$model" = no_contact ] || shared+=(contact art)
    mkdir -p "$run/weights" "$run/cache"
    for stage in "${shared[@]}"; do
        [ -f "$run/weights/$stage.safetensors" ] || cp "$ROOT/$BASE/weights/$stage.safetensors" "$run/weights/"
    done
    # The precomputed inputs of the shared stages (their keys name the modules they came from).
    # (none on a fresh clone: the stages then make them)
    for f in "$ROOT/$BASE"/cache/contact_bank_*.pt "$ROOT/$BASE"/cache/dual_*.pt; do
        [ -f "$f" ] || continue
        [ -f "$run/cache/$(basename "$f")" ] || cp "$f" "$run/cache/"
    done
    if [ "$model" = no_contact ]; then
        "${T[@]}" --out "$run" "${ablation[@]}" --stage art --steps "$ART_STEPS" --threads 2
    fi
    "${T[@]}" --out "$run" "${ablation[@]}" --stage dual --steps "$STEPS" --warmup "$WARMUP" --compile --threads 2
    [ -f "$run/weights/dual.safetensors" ] || exit 0   # out of budget: run again to resume
    "${T[@]}" --out "$run" "${ablation[@]}" --stage export --export "$ROOT/$OUT/$model.safetensors"
done

run="$ROOT/$OUT/no_refine"
mkdir -p "$run/weights"
for stage in contact mani art dual; do
    cp "$ROOT/$OUT/full/weights/$stage.safetensors" "$run/weights/"
done
"${T[@]}" --out "$run" --ablation no_refine --stage export --val-split none --export "$ROOT/$OUT/no_refine.safetensors"
echo "ALL DONE: $OUT/{full,flattened,no_art,no_contact,no_refine}.safetensors"
