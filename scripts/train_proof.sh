#!/usr/bin/env bash
# make proof: track VIDEOS -> speaker-disjoint split -> train stage 1 + 2 -> evaluate -> OUT/results.{json,md}, OUT/final.pt
# Usage: scripts/train_proof.sh VIDEOS OUT   (environment: BIN, SPEAKERS, TEST_SPEAKERS, SEED, STEPS1, STEPS2,
#        THREADS, OTHER = more inputs scored with final.pt (--split all), e.g. "a.mp4 b.mp4",
#        REFERENCE_S = the speaker reference of the second scoring of each folder: "auto" (default: evaluate's
#        own default, each clip's first 2 s when two windows are left after them) or S seconds (0: no second run);
#        the first scoring always has no reference (--reference-seconds 0, the paper's protocol),
#        VAL_SPEAKERS = K training speakers held out (train --val-speakers, best.pt by their raw mouth r) and
#        the advance + smoothing + shrinkage of final.pt fitted on them (hdtf3d calibrate; default 3, 0: none),
#        PICK = which checkpoint of each stage is kept: last.pt (default) or best.pt,
#        REFIT = 1 (default): after calibrating, train the same recipe again on every training speaker (none
#        held out) and give that model the calibration (hdtf3d calibrate --from): the refit; 0: final.pt is
#        the calibrated held-out run (OUT/calibrated.pt either way),
#        SEEDS = how many seeds (SEED, SEED+1, ...) the refit averages (hdtf3d ensemble; default 5),
#        FINAL = all (default): the test split is scored with the refit (OUT/proof.pt: it never saw a test
#        speaker), then the same recipe is trained again on every clip, test ones too (train --split all,
#        SEEDS seeds, the same calibration): final.pt, which scores OTHER; train: final.pt is the refit and
#        scores both (so does it, as there is nothing to release, with REFIT=0 or VAL_SPEAKERS=0),
#        JOBS = training jobs run at once (the held-out run, each refit seed and each release seed; default:
#        usable cores / THREADS),
#        DATASET_ARGS = more options of both hdtf3d dataset runs, e.g. "--av-align")
set -euo pipefail
VIDEOS=${1:?VIDEOS}; OUT=${2:?OUT}
BIN=${BIN:-.venv/bin}; TEST_SPEAKERS=${TEST_SPEAKERS:-6}; SEED=${SEED:-0}
STEPS1=${STEPS1:-1000}; STEPS2=${STEPS2:-100}; THREADS=${THREADS:-1}; OTHER=${OTHER:-}; REFERENCE_S=${REFERENCE_S:-auto}
VAL_SPEAKERS=${VAL_SPEAKERS:-3}; REFIT=${REFIT:-1}; SEEDS=${SEEDS:-5}; FINAL=${FINAL:-all}
[[ "$FINAL" == all || "$FINAL" == train ]] || { echo "proof: FINAL must be all or train, not $FINAL" >&2; exit 2; }
JOBS=${JOBS:-$(( $(nproc 2>/dev/null || echo 1) / THREADS ))}; (( JOBS >= 1 )) || JOBS=1
pick=${PICK:-last.pt}
mkdir -p "$OUT"
: > "$OUT/commands.txt"
declare -A T
run() {  # NAME CMD...: run, log the command, time it
  local name=$1; shift
  echo "$*" >> "$OUT/commands.txt"
  local t0 rc=0; t0=$(date +%s)
  "$@" || rc=$?
  T[$name]=$(( $(date +%s) - t0 ))
  return $rc
}
spk=()
if [[ -n "${SPEAKERS:-}" && -f "$SPEAKERS" ]]; then
  # the speakers file is used only when it lists every video of VIDEOS (else: the clip-id rule, said here)
  missing=$(find "$VIDEOS" -maxdepth 1 -type f \( -name '*.mp4' -o -name '*.mov' -o -name '*.mkv' -o -name '*.avi' \) \
            -exec basename {} \; | sed 's/\.[^.]*$//' | while read -r c; do grep -q "^$c," "$SPEAKERS" || echo "$c"; done)
  if [[ -z "$missing" ]]; then spk=(--speakers "$SPEAKERS"); else
    echo "proof: $SPEAKERS does not list every clip of $VIDEOS: speakers from the clip ids" >&2; fi
fi
run dataset "$BIN/hdtf3d" dataset "$VIDEOS" -o "$OUT/shards" --workers 1 --encoders off \
  --split-test-speakers "$TEST_SPEAKERS" --seed "$SEED" "${spk[@]}" ${DATASET_ARGS:-} || [[ $? == 1 ]]  # 1: some clips failed
# Training: the held-out run (+ its calibration) and the REFIT seeds are independent single-threaded jobs,
# run JOBS at a time (default: the usable cores); each job's output in OUT/logs/NAME.log.
mkdir -p "$OUT/logs" "$OUT/.times" "$OUT/.status" "$OUT/.span"
rm -f "$OUT"/.times/* "$OUT"/.status/* "$OUT"/.span/*
rm -f "$OUT"/{proof,final,calibrated,ensemble,ensemble_release}.pt \
      "$OUT"/{calibration,refit,release,ensemble,ensemble_release}.json  # an earlier run's: never reported
step() {  # NAME CMD...: one timed, logged step of a background job (its status returned, never exits)
  local name=$1 t0 rc=0; shift
  echo "$*" >> "$OUT/commands.txt"
  t0=$(date +%s)
  "$@" || rc=$?
  echo $(( $(date +%s) - t0 )) > "$OUT/.times/$name"
  return $rc
}
heldout() {  # stage 1 + 2 with VAL_SPEAKERS held out, then calibrate on them
  local v1=() v2=()
  if [[ "$VAL_SPEAKERS" != 0 ]]; then
    v1=(--val-speakers "$VAL_SPEAKERS" --val-every 250); v2=(--val-speakers "$VAL_SPEAKERS" --val-every 50); fi
  step stage1 "$BIN/hdtf3d" train "$OUT/shards" --out "$OUT/s1" --steps "$STEPS1" --threads "$THREADS" \
      --seed "$SEED" "${v1[@]}" --json &&
    step stage2 "$BIN/hdtf3d" train "$OUT/shards" --out "$OUT/s2" --stage 2 --init "$OUT/s1/$pick" \
      --steps "$STEPS2" --threads "$THREADS" --seed "$SEED" "${v2[@]}" --json &&
    cp "$OUT/s2/$pick" "$OUT/final.pt" || return 1
  if [[ "$VAL_SPEAKERS" != 0 ]]; then
    step calibrate "$BIN/hdtf3d" calibrate "$OUT/final.pt" "$OUT/shards" --out "$OUT/calibrated.pt" --json \
      > "$OUT/calibration.json" && cp "$OUT/calibrated.pt" "$OUT/final.pt"
  fi
}
refit() {  # K SEED [NAME DIR SPLIT]: the same recipe on every training speaker (none held out), into
  #         OUT/DIR$SEED (default all_seed), on the manifest split SPLIT (default train; all: test clips too);
  #         its steps timed as NAME$K_stage1/2 (default refit)
  local name=${3:-refit} dir=${4:-all_seed} split=${5:-train}
  step "$name$1_stage1" "$BIN/hdtf3d" train "$OUT/shards" --out "$OUT/$dir$2/s1" --steps "$STEPS1" \
      --threads "$THREADS" --seed "$2" --split "$split" --json &&
    step "$name$1_stage2" "$BIN/hdtf3d" train "$OUT/shards" --out "$OUT/$dir$2/s2" --stage 2 \
      --init "$OUT/$dir$2/s1/last.pt" --steps "$STEPS2" --threads "$THREADS" --seed "$2" --split "$split" --json
}
first_failed() {  # the first finished job whose status is not 0 (none: status 1)
  local f
  for f in "$OUT"/.status/*; do
    if [[ -e "$f" && "$(cat "$f")" != 0 ]]; then basename "$f"; return 0; fi
  done
  return 1
}
stop_jobs() {  # every running job and the command it runs (its child): on a failure, a signal or exit
  local p
  for p in $(jobs -pr); do pkill -TERM -P "$p" 2>/dev/null || true; kill -TERM "$p" 2>/dev/null || true; done
}
trap stop_jobs EXIT
trap 'stop_jobs; exit 143' TERM
trap 'stop_jobs; exit 130' INT
spawn() {  # NAME FUNC ARGS...: FUNC in the background once fewer than JOBS jobs run (none after a failure);
  #          its status in OUT/.status/NAME, its start and end times in OUT/.span/NAME
  while (( $(jobs -rp | wc -l) >= JOBS )); do wait -n || true; done
  if first_failed > /dev/null; then return 0; fi
  ( start=$(date +%s.%N); rc=0; "${@:2}" > "$OUT/logs/$1.log" 2>&1 || rc=$?
    echo "$start $(date +%s.%N)" > "$OUT/.span/$1"; echo "$rc" > "$OUT/.status/$1" ) &
}
t0=$(date +%s)
jobs_run=(heldout)
spawn heldout heldout
members=(); release=()
if [[ "$VAL_SPEAKERS" != 0 && "$REFIT" != 0 ]]; then
  for ((k = 0; k < SEEDS; k++)); do
    spawn "refit$k" refit "$k" $((SEED + k)); jobs_run+=("refit$k"); members+=("$OUT/all_seed$((SEED + k))/s2/last.pt")
  done
  if [[ "$FINAL" == all ]]; then
    for ((k = 0; k < SEEDS; k++)); do
      spawn "release$k" refit "$k" $((SEED + k)) release release_seed all; jobs_run+=("release$k")
      release+=("$OUT/release_seed$((SEED + k))/s2/last.pt")
    done
  fi
fi
while (( $(jobs -rp | wc -l) > 0 )) && ! first_failed > /dev/null; do wait -n || true; done
T[training_wall]=$(( $(date +%s) - t0 ))
if failed=$(first_failed); then  # stop the others now, not after they finish
  stop_jobs; wait
  echo "proof: $failed failed (its output: $OUT/logs/$failed.log)" >&2; tail -n 20 "$OUT/logs/$failed.log" >&2; exit 1
fi
for name in "${jobs_run[@]}"; do
  if [[ "$(cat "$OUT/.status/$name" 2>/dev/null)" != 0 ]]; then
    echo "proof: $name did not finish (its output: $OUT/logs/$name.log)" >&2; exit 1
  fi
done
for f in "$OUT"/.times/*; do T[$(basename "$f")]=$(cat "$f"); done
combine() {  # NAME ENSEMBLE OUTFILE MEMBERS...: the mean of the members (one: itself) as OUT/ENSEMBLE.pt,
  #           with the held-out run's calibration, as OUTFILE (records: OUT/ENSEMBLE.json, OUT/NAME.json)
  local name=$1 ens=$2 out=$3 model=$4; shift 3
  if (( $# > 1 )); then
    run "$ens" "$BIN/hdtf3d" ensemble "$@" --out "$OUT/$ens.pt" --json > "$OUT/$ens.json"
    model=$OUT/$ens.pt
  fi
  run "copy_calibration_$name" "$BIN/hdtf3d" calibrate "$model" --from "$OUT/calibrated.pt" --out "$out" --json \
    > "$OUT/$name.json"
}
proof=$OUT/final.pt  # the model the test split is scored with: it never saw a test speaker
if (( ${#members[@]} )); then  # the refit (mean of its seeds) with the held-out run's calibration
  if (( ${#release[@]} )); then proof=$OUT/proof.pt; fi
  combine refit ensemble "$proof" "${members[@]}"
fi
if (( ${#release[@]} )); then  # every clip, test ones too (train --split all), same calibration: final.pt
  combine release ensemble_release "$OUT/final.pt" "${release[@]}"
fi
echo "$BIN/hdtf3d evaluate $proof $OUT/shards --split test --reference-seconds 0 --json > $OUT/eval_test.json" \
  >> "$OUT/commands.txt"
t0=$(date +%s)
"$BIN/hdtf3d" evaluate "$proof" "$OUT/shards" --split test --reference-seconds 0 --json > "$OUT/eval_test.json"
T[evaluate_test]=$(( $(date +%s) - t0 ))
runs=("test=$OUT/eval_test.json")
score() {  # NAME SHARDS SPLIT MODEL: evaluate MODEL with the speaker reference, add the run
  local ref=(); [[ "$REFERENCE_S" == auto ]] || ref=(--reference-seconds "$REFERENCE_S")
  echo "$BIN/hdtf3d evaluate $4 $2 --split $3 ${ref[*]} --json > $OUT/eval_$1.json" >> "$OUT/commands.txt"
  local t0; t0=$(date +%s)
  "$BIN/hdtf3d" evaluate "$4" "$2" --split "$3" "${ref[@]}" --json > "$OUT/eval_$1.json"
  T[evaluate_$1]=$(( $(date +%s) - t0 ))
  runs+=("$1=$OUT/eval_$1.json")
}
[[ "$REFERENCE_S" == 0 ]] || score test_ref "$OUT/shards" test "$proof"
if [[ -n "$OTHER" ]]; then
  # shellcheck disable=SC2086
  run dataset_other "$BIN/hdtf3d" dataset $OTHER -o "$OUT/other_shards" --workers 1 --encoders off ${DATASET_ARGS:-} \
    || [[ $? == 1 ]]
  echo "$BIN/hdtf3d evaluate $OUT/final.pt $OUT/other_shards --split all --reference-seconds 0 --json" \
    "> $OUT/eval_other.json" >> "$OUT/commands.txt"
  t0=$(date +%s)
  "$BIN/hdtf3d" evaluate "$OUT/final.pt" "$OUT/other_shards" --split all --reference-seconds 0 --json \
    > "$OUT/eval_other.json"
  T[evaluate_other]=$(( $(date +%s) - t0 ))
  runs+=("other=$OUT/eval_other.json")
  [[ "$REFERENCE_S" == 0 ]] || score other_ref "$OUT/other_shards" all "$OUT/final.pt"
fi
{ echo "{"; first=1; for k in "${!T[@]}"; do [[ $first == 1 ]] || echo ","; first=0; printf '"%s": %s' "$k" "${T[$k]}"; done; echo "}"; } > "$OUT/timings.json"
"$BIN/python" -m hdtf3d.train.report "$OUT" "${runs[@]}"
cat "$OUT/results.md"
