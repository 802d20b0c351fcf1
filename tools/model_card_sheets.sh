#!/usr/bin/env bash
# The model card's contact sheets (docs/model-card.md): eight held-out prompts generated with a
# model file, each written as a motion JSON and drawn by `duethoi preview`, plus the README's own
# generate command. Seed 0, the engine's default sampler (DDIM 50, guidance 2.5), CPU backend.
#
#   tools/model_card_sheets.sh [MODEL] [OUT]   # defaults: the shipped file, docs/img/model-card
set -euo pipefail
cd "$(dirname "$0")/.."
MODEL=${1:-weights/duethoi-small.safetensors}
OUT=${2:-docs/img/model-card}
BIN=${BIN:-target/release/duethoi}
JAR=tests/fixtures/objects/plain_lid_jar/plain_lid_jar.json
mkdir -p "$OUT"
TMP=$(mktemp -d)
trap 'rm -rf "$TMP"' EXIT

sheet() {  # name, then generate's object and text options
    local name=$1
    shift
    "$BIN" generate --model "$MODEL" --backend cpu --seed 0 "$@" -o "$TMP/$name.json"
    local extra=()
    if [ "$1" = "--object-file" ]; then extra=(--object-file "$2"); fi
    "$BIN" preview "$TMP/$name.json" "${extra[@]}" --frames 8 --columns 4 --size 400x260 -o "$OUT/$name.png"
}

sheet laptop_both --object laptop --text "open the laptop with both hands"
sheet box_one --object box --text "open the lid of the box with the right hand"
sheet mug_lift --object mug --text "lift the mug with the right hand"
sheet bottle_pour --object bottle --text "pour from the bottle with the right hand"
sheet bowl_pass --object bowl --text "pick up the bowl with the right hand and pass it to the left hand"
sheet oven_unseen --object oven --text "open the oven with the left hand"
sheet jar_user --object-file "$JAR" --text "open the jar with the right hand"
sheet box_unseen_phrasing --object box --text "it takes both hands to lift the box"
echo "sheets in $OUT"
