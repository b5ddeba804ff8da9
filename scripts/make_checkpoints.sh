#!/usr/bin/env bash
# Rebuild the shipped classroom checkpoints as they were made (about 3.5 h on 2 CPU cores without native bf16):
#   pairs → VAE (8000 steps, then fine-tuned 3000 with --init) → held-out VAE metrics → refiner (variant
#   full) → held-out refiner metrics. (The first VAE run saw 359 of the pairs because of a since-fixed bug;
#   rerun here it sees all 714, so its numbers will differ slightly.)
# Each step is a dg3dlab command; each writes a manifest next to its checkpoint.
#   bash scripts/make_checkpoints.sh [--dry-run]   # --dry-run: print the commands instead of running them
# Settings from the environment: DG (the dg3dlab command), PAIRS, RUN (the VAE runs).
set -euo pipefail
case "${1:-}" in
    -h|--help) sed -n '2,/^set /p' "$0" | sed -e '$d' -e 's/^# \{0,1\}//'; exit 0 ;;
    --dry-run) RUN_=echo ;;
    "") RUN_= ;;
    *) echo "make_checkpoints: unknown option $1 (try --help)" >&2; exit 2 ;;
esac
DG=${DG:-.venv/bin/dg3dlab}
PAIRS=${PAIRS:-runs/pairs-classroom-s0}
CK=data_samples/checkpoints
RUN=${RUN:-runs/vae-classroom}

$RUN_ $DG pairs --n 800 --seed 0 --out "$PAIRS" --workers 2
$RUN_ $DG train-vae --preset classroom --steps 8000 --out "$RUN/first/vae_classroom.pt" --data "$PAIRS"
$RUN_ $DG train-vae --preset classroom --init "$RUN/first/vae_classroom.pt" --lr 3e-4 --steps 3000 \
    --out "$RUN/vae_classroom.pt" --data "$PAIRS"
$RUN_ cp "$RUN/vae_classroom.pt" "$RUN/vae_classroom.manifest.json" "$RUN/vae_classroom.history.json" "$CK/"
$RUN_ $DG eval-vae --vae "$CK/vae_classroom.pt" --data "$PAIRS" --narrow-band 0.04 --record
$RUN_ $DG train-flow --preset classroom --variant full --out runs/refiner-classroom/refiner_classroom.pt --data "$PAIRS"
$RUN_ cp runs/refiner-classroom/refiner_classroom.{pt,manifest.json,history.json} "$CK/"
$RUN_ $DG eval-flow --refiner "$CK/refiner_classroom.pt" --data "$PAIRS" --record
