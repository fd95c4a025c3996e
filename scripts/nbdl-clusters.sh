#!/usr/bin/env bash
# Fits every run of the three public NBDL folders with PD, reflex and VCR/CCR
# (`collic validate nbdl`, docs/validation.md section 2), stores each fit as a
# parameter set in a fresh SQLite database (`--db`), then clusters the sets
# per controller and normalisation with `collic cluster` (docs/validation.md
# section 3) and samples a 1000-occupant PD fleet.
# Usage: scripts/nbdl-clusters.sh [collic binary] [shared folder]   (from the repository root)
set -euo pipefail
COLLIC=${1:-target/release/collic}
SHARED=${2:-${COLLIC_SHARED:-../shared}}
D="$SHARED/data"
mkdir -p out
rm -f out/nbdl.db out/nbdl.db-wal out/nbdl.db-shm
"$COLLIC" validate nbdl "$D/nbdl-8g-frontal" "$D/nbdl-12g-frontal" "$D/nbdl-15g-frontal" \
  --controller pd,reflex,vcr-ccr --db out/nbdl.db -o out/nbdl-validate.json | tee out/nbdl-validate.txt
for c in pd reflex vcr-ccr; do
  for n in bounds zscore; do
    "$COLLIC" cluster --db out/nbdl.db --controller "$c" --normalise "$n" --seed 1 -o "out/nbdl-clusters-$c-$n.json"
  done
done
"$COLLIC" cluster --db out/nbdl.db --controller pd --seed 1 --fleet-size 1000 --format csv -o out/nbdl-fleet-pd.csv
