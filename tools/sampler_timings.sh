#!/usr/bin/env bash
# Seconds per sequence of each sampler setting of docs/results.md ("Samplers and guidance"): the
# README's prompt on the CPU backend, the model's own output (--no-contact-fit), from start to
# written file; three runs each (DDPM once). Run it on an idle machine.
#   tools/sampler_timings.sh            # DUETHOI=target/release/duethoi
set -euo pipefail
cd "$(dirname "$0")/.."
D=${DUETHOI:-target/release/duethoi}
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
lscpu | grep -E "Model name|^CPU\(s\)"
for s in "ddpm 2.5:--sampler ddpm --guidance 2.5" "ddim50 2.5:--steps 50 --guidance 2.5" "ddim20 2.5:--steps 20 --guidance 2.5" "ddim10 2.5:--steps 10 --guidance 2.5" "ddim50 1:--steps 50 --guidance 1" "ddim50 4:--steps 50 --guidance 4"; do
  reps=3; [ "${s%%:*}" = "ddpm 2.5" ] && reps=1
  t=()
  for r in $(seq $reps); do
    start=$(date +%s%N)
    "$D" generate --object laptop --text "open the laptop with both hands" --backend cpu --no-contact-fit ${s#*:} -o "$out/timing.json" 2>/dev/null
    t+=("$(awk -v a="$start" -v b="$(date +%s%N)" 'BEGIN { printf "%.2f", (b - a) / 1e9 }')")
  done
  echo "${s%%:*}: ${t[*]} s"
done
