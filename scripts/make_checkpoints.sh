#!/usr/bin/env bash
# Rebuild the shipped classroom checkpoints as they were made (about 5 h on 2 CPU cores without native bf16,
# about 2 h with it):
#   1. the families-only models (vae_classroom.pt, refiner_classroom.pt): pairs of the ten families → VAE (8000 steps, then
#      fine-tuned 3000 with --init) → held-out VAE metrics → refiner (variant full) → its metrics. (The
#      first VAE run saw 359 of the pairs because of a since-fixed bug; rerun here it sees all 714, so
#      its numbers will differ slightly.)
#   2. models trained on families and composed shapes: a 3000-pair folder with composed share 0.5 → the
#      families VAE fine-tuned 8000 steps on it → the families refiner fine-tuned 6000 steps on its latents.
#   3. the default models (*_mix.pt): a 3600-pair folder with composed share 0.4 and plain (detail-free) share
#      0.2 → 2.'s VAE fine-tuned 4000 steps on it → held-out VAE metrics → 2.'s refiner fine-tuned 6000 steps
#      on the new VAE's latents → its metrics → OOD calibration → eval-shapes on the composed, simple and
#      out-of-family sets.
# Each step is a dg3dlab command; each writes a manifest next to its checkpoint.
#   bash scripts/make_checkpoints.sh [--dry-run]   # --dry-run: print the commands instead of running them
# Settings from the environment: DG (the dg3dlab command), PAIRS, MIX, PLAIN_MIX, RUN (the VAE runs).
set -euo pipefail
case "${1:-}" in
    -h|--help) sed -n '2,/^set /p' "$0" | sed -e '$d' -e 's/^# \{0,1\}//'; exit 0 ;;
    --dry-run) RUN_=echo ;;
    "") RUN_= ;;
    *) echo "make_checkpoints: unknown option $1 (try --help)" >&2; exit 2 ;;
esac
DG=${DG:-.venv/bin/dg3dlab}
PAIRS=${PAIRS:-runs/pairs-classroom-s0}
MIX=${MIX:-runs/pairs-mix-s0}
PLAIN_MIX=${PLAIN_MIX:-runs/pairs-mixplain-s0}
CK=data_samples/checkpoints
RUN=${RUN:-runs/vae-classroom}

$RUN_ $DG pairs --n 800 --seed 0 --out "$PAIRS" --workers 2
$RUN_ $DG train-vae --preset classroom --steps 8000 --out "$RUN/first/vae_classroom.pt" --data "$PAIRS"
$RUN_ $DG train-vae --preset classroom --init "$RUN/first/vae_classroom.pt" --lr 3e-4 --steps 3000 \
    --out "$RUN/vae_classroom.pt" --data "$PAIRS"
$RUN_ cp "$RUN/vae_classroom.pt" "$RUN/vae_classroom.manifest.json" "$RUN/vae_classroom.history.json" "$CK/"
$RUN_ $DG eval-vae --vae "$CK/vae_classroom.pt" --data "$PAIRS" --narrow-band 0.04 --record
$RUN_ $DG train-flow --preset classroom --variant full --vae "$CK/vae_classroom.pt" \
    --out runs/refiner-classroom/refiner_classroom.pt --data "$PAIRS"
$RUN_ cp runs/refiner-classroom/refiner_classroom.{pt,manifest.json,history.json} "$CK/"
$RUN_ $DG eval-flow --refiner "$CK/refiner_classroom.pt" --vae "$CK/vae_classroom.pt" --data "$PAIRS" --record

# 2. families + composed shapes (the defaults of commit f4878db; kept under runs/ as the start of 3.)
$RUN_ $DG pairs --n 3000 --seed 0 --composed-share 0.5 --out "$MIX" --workers 2
$RUN_ $DG train-vae --preset classroom --init "$CK/vae_classroom.pt" --lr 5e-4 --steps 8000 \
    --n-pairs 3000 --data "$MIX" --out runs/vae-mix/vae_classroom.pt
$RUN_ $DG train-flow --preset classroom --variant full --init "$CK/refiner_classroom.pt" \
    --vae runs/vae-mix/vae_classroom.pt --steps 6000 --data "$MIX" --out runs/refiner-mix/refiner_classroom.pt

# 3. families + composed + plain (detail-free) shapes: the defaults, fine-tuned from 2.
$RUN_ $DG pairs --n 3600 --seed 0 --composed-share 0.4 --plain-share 0.2 --out "$PLAIN_MIX" --workers 2
$RUN_ $DG train-vae --preset classroom --init runs/vae-mix/vae_classroom.pt --lr 3e-4 --steps 4000 \
    --n-pairs 3600 --data "$PLAIN_MIX" --out runs/vae-mixplain/vae_classroom.pt
for f in pt manifest.json history.json; do $RUN_ cp "runs/vae-mixplain/vae_classroom.$f" "$CK/vae_classroom_mix.$f"; done
$RUN_ $DG eval-vae --vae "$CK/vae_classroom_mix.pt" --data "$PAIRS" --narrow-band 0.04 --record
$RUN_ $DG train-flow --preset classroom --variant full --init runs/refiner-mix/refiner_classroom.pt \
    --vae "$CK/vae_classroom_mix.pt" --steps 6000 --data "$PLAIN_MIX" --out runs/refiner-mixplain/refiner_classroom.pt
for f in pt manifest.json history.json; do
    $RUN_ cp "runs/refiner-mixplain/refiner_classroom.$f" "$CK/refiner_classroom_mix.$f"; done
$RUN_ $DG eval-flow --refiner "$CK/refiner_classroom_mix.pt" --vae "$CK/vae_classroom_mix.pt" --data "$PAIRS" --record
$RUN_ $DG calibrate-ood --data "$PLAIN_MIX" --n-train 400 --n-heldout 60 --out results/ood \
    --refiner "$CK/refiner_classroom_mix.pt" --vae "$CK/vae_classroom_mix.pt" \
    --install "$CK/refiner_classroom_mix.ood.json"
$RUN_ $DG eval-shapes simple out-of-family composed-test --out results/generalisation/mixed-models \
    --label mixed --beside no-plain=results/generalisation/mixed-models-no-plain \
    --beside families=results/generalisation/families-models \
    --refiner "$CK/refiner_classroom_mix.pt" --vae "$CK/vae_classroom_mix.pt"
