#!/usr/bin/env bash
# Rebuild the shipped classroom checkpoints exactly as they were made (about 90 min on 2 CPU cores):
#   pairs → VAE → held-out VAE metrics → refiner (variant full) → held-out refiner metrics.
# Each step is a dg3dlab command; each writes a manifest next to its checkpoint.
set -euo pipefail
DG=${DG:-.venv/bin/dg3dlab}
PAIRS=${PAIRS:-runs/pairs-classroom-s0}
CK=data_samples/checkpoints
RUN=${RUN:-runs/vae-classroom}

$DG pairs --n 800 --seed 0 --out "$PAIRS" --workers 2
$DG train-vae --preset classroom --out "$RUN/vae_classroom.pt" --data "$PAIRS"
cp "$RUN/vae_classroom.pt" "$RUN/vae_classroom.manifest.json" "$RUN/vae_classroom.history.json" "$CK/"
$DG eval-vae --ckpt "$CK/vae_classroom.pt" --data "$PAIRS" --record
$DG train-flow --preset classroom --variant full --out runs/refiner-classroom/refiner_classroom.pt --data "$PAIRS"
cp runs/refiner-classroom/refiner_classroom.{pt,manifest.json,history.json} "$CK/"
$DG eval-flow --ckpt "$CK/refiner_classroom.pt" --data "$PAIRS" --record
