#!/usr/bin/env bash
# Proof that the shards teach (README "Training on real data"): track three speakers, train stage 1 + 2
# on two of them, evaluate on the held-back one against both baselines.
#   bash scripts/train_proof.sh [OUT_DIR] [HDTF3D] [MEDIA]  (defaults: runs/proof, .venv/bin/hdtf3d,
#   ../shared/media); STEPS1 / STEPS2 override the step counts.
# Needs ../shared/media (the three clips). CPU only, a few minutes on 2 cores.
set -euo pipefail
OUT=${1:-runs/proof}
HDTF3D=${2:-.venv/bin/hdtf3d}
MEDIA=${3:-../shared/media}
STEPS1=${STEPS1:-300}
STEPS2=${STEPS2:-60}
mkdir -p "$OUT"
cat > "$OUT/split.txt" <<SPLIT
hdtf_RD_Radio34_000 train
lp_s18_1280x720 train
vrt_face4 test
SPLIT
"$HDTF3D" dataset "$MEDIA/hdtf_RD_Radio34_000.mp4" "$MEDIA/lp_s18_1280x720.mp4" "$MEDIA/vrt_face4.mp4" \
    -o "$OUT/shards" --split-file "$OUT/split.txt" --workers 1
rm -rf "$OUT/s1" "$OUT/s2"  # the dataset step resumes (skips clips already tracked); training restarts
"$HDTF3D" train "$OUT/shards" --out "$OUT/s1" --steps "$STEPS1" --lr 1e-3 --threads 1 --json > "$OUT/s1.json"
"$HDTF3D" train "$OUT/shards" --out "$OUT/s2" --stage 2 --init "$OUT/s1/last.pt" --steps "$STEPS2" \
    --lr 1e-4 --threads 1 --json > "$OUT/s2.json"
for run in s1 s2; do
    "$HDTF3D" evaluate "$OUT/$run/last.pt" "$OUT/shards" --split test --json > "$OUT/eval_$run.json"
    "$HDTF3D" evaluate "$OUT/$run/last.pt" "$OUT/shards" --split train --json > "$OUT/eval_train_$run.json"
    "$HDTF3D" evaluate "$OUT/$run/last.pt" "$OUT/shards" --split test
done
