#!/usr/bin/env bash
# The lecture VAE preset, measured: train it (its steps fixed by the preset), then evaluate it on the
# held-out pairs with a picture. Writes results/vae-lecture/{manifest,history,eval}.json + preview.png.
# About 15 min of training on 2 CPU cores without native bf16, plus ~15 min for the 800 pairs when
# PAIRS does not exist yet (the lecture preset trains on the first 400 pairs of a classroom folder;
# its 86 held-out pairs need all 800).
#   bash research/lecture_vae.sh [--dry-run]   # --dry-run: print the commands instead of running them
# Settings from the environment: DG (the dg3dlab command), PAIRS, RUN (checkpoints), OUT (results).
set -euo pipefail
case "${1:-}" in
    -h|--help) sed -n '2,/^set /p' "$0" | sed -e '$d' -e 's/^# \{0,1\}//'; exit 0 ;;
    --dry-run) RUN_=echo ;;
    "") RUN_= ;;
    *) echo "lecture_vae: unknown option $1 (try --help)" >&2; exit 2 ;;
esac
DG=${DG:-.venv/bin/dg3dlab}
PAIRS=${PAIRS:-runs/pairs-classroom-s0}
RUN=${RUN:-runs/vae-lecture}
OUT=${OUT:-results/vae-lecture}

[ -d "$PAIRS" ] || $RUN_ $DG pairs --n 800 --seed 0 --out "$PAIRS" --workers 2   # training reads the first 400
$RUN_ $DG train-vae --preset lecture --out "$RUN/vae_lecture.pt" --data "$PAIRS"
$RUN_ mkdir -p "$OUT"
$RUN_ cp "$RUN/vae_lecture.manifest.json" "$OUT/manifest.json"
$RUN_ cp "$RUN/vae_lecture.history.json" "$OUT/history.json"
if [ -n "$RUN_" ]; then
    echo $DG eval-vae --vae "$RUN/vae_lecture.pt" --data "$PAIRS" --narrow-band 0.03 --json \
        --preview "$OUT/preview.png"
    exit 0
fi
$DG eval-vae --vae "$RUN/vae_lecture.pt" --data "$PAIRS" --narrow-band 0.03 --json \
    --preview "$OUT/preview.png" > "$OUT/eval.json.tmp"
mv "$OUT/eval.json.tmp" "$OUT/eval.json"
