#!/usr/bin/env bash
# The studio's default generalist, trained on the procedural object universe (issue 13),
# end to end and resumable: re-run the same command after any stop — generated object
# files are kept, finished (object, scene) units are skipped, and training continues from
# its last atomic state.
#
#   objects: the 20 paper training objects + N_UNIVERSE procedural objects drawn with
#            generator seed 1000 (`studio objects generate` refuses shapes within IoU 0.9
#            of any held-out object); a validation set of 20 procedural objects from seed
#            2000 is generated too and never trained on: choices are made on it.
#   data:    paper objects x 4 scenes x (500 sweep + 200 wiggle), universe objects x 2
#            scenes x (300 sweep + 120 wiggle), all at 96 px, 60 deg 4x MSAA wrist
#            cameras, plug and housing colours over the whole hue range, wrist camera
#            mounts jittered by up to 1 mm / 1 deg per scene
#   train:   u1 from the paper-protocol generalist (checkpoints/paper_generalist, = v8), lr
#            2e-4, Δψ weighted 2, STEPS steps x batch 32, bf16, on 75 % of the episodes
#   then the stages u2 (longer), u3 (+ top-face wiggle), u4 (+ round plugs wiggled at the
#   yaw they arrive at), u5 (longer) and u9 (+ u6's data and a wide universe), each from the
#   one before (below; docs/RESULTS.md)
#   (the shipped u1 was trained on 351 of the 400 universe units: its collection was
#   stopped to leave time to train; see docs/RESULTS.md)
# Environment: N_UNIVERSE (200), STEPS (4000), WORKERS (1), THREADS (1), FRACTION (0.75),
# ROOT_RUNS (runs/universe), INIT (the paper-protocol checkpoint).
set -euo pipefail
cd "$(dirname "$0")/.."
export MUJOCO_GL=egl
N=${N_UNIVERSE:-200}
STEPS=${STEPS:-4000}
R=${ROOT_RUNS:-runs/universe}
INIT=${INIT:-checkpoints/paper_generalist.safetensors}
[[ -f $INIT ]] || INIT=checkpoints/generalist.safetensors
W=(--workers "${WORKERS:-1}")
.venv/bin/studio collect dataset --help | grep -q -- --workers || W=()
RAND=(--object-colors random --cam-jitter-mm 1 --cam-jitter-deg 1)
mkdir -p "$R"
[[ -f $R/objects_train/DONE ]] || {
  .venv/bin/studio objects generate --n "$N" --seed 1000 --out "$R/objects_train"
  touch "$R/objects_train/DONE"; }
[[ -f $R/objects_val/DONE ]] || {
  .venv/bin/studio objects generate --n 20 --seed 2000 --out "$R/objects_val"
  touch "$R/objects_val/DONE"; }
.venv/bin/studio collect dataset --objects train --scenes 4 --sweep 500 --wiggle 200 --out "$R/paper_data" \
  --seed 11 "${RAND[@]}" "${W[@]}"
.venv/bin/studio collect dataset --objects "$R/objects_train" --scenes 2 --sweep 300 --wiggle 120 \
  --out "$R/universe_data" --seed 12 "${RAND[@]}" "${W[@]}"
# --threads 1: with other work on the cores, two OpenMP threads stalled each other (0.13
# against 2-3.7 steps/s); --preload needs ~11 GB for the whole data at 96 px.
.venv/bin/studio train --data "$R/paper_data" "$R/universe_data" --init "$INIT" --out "$R/universe_u1.safetensors" \
  --steps "$STEPS" --batch 32 --lr 2e-4 --yaw-weight 2 --ckpt-every 250 --val-every "$((STEPS / 2))" --seed 21 \
  --precision bf16 --threads "${THREADS:-1}" --preload --fraction "${FRACTION:-0.75}"
# Session 8 stages of the shipped default (u3). u2: the same data with all 400 universe units,
# longer. (The shipped u3 started from u2's state at step 3500 of these 6000: u2 was stopped
# there by hand for time, with the cosine schedule planned for 6000; this line runs the
# planned stage.) Then top-face wiggle frames (the fine-tune's scripted operator: rub power 1,
# lift to move), where the failed held-out trials of u1 ended, and u3 on everything.
U1="$R/universe_u1.safetensors"
.venv/bin/studio train --data "$R/paper_data" "$R/universe_data" --init "$U1" --out "$R/universe_u2.safetensors" \
  --steps 6000 --batch 32 --lr 1.5e-4 --yaw-weight 2 --ckpt-every 250 --val-every 3000 --seed 22 \
  --precision bf16 --threads "${THREADS:-1}" --preload --fraction 0.85
TOP=(--sweep 0 --object-colors random --cam-jitter-mm 1 --cam-jitter-deg 1 --wiggle-rub-power 1 --wiggle-lift-to-move)
.venv/bin/studio collect dataset --objects "$R/objects_train" --scenes 1 --wiggle 150 --out "$R/topface_universe" \
  --seed 13 "${TOP[@]}" "${W[@]}"
.venv/bin/studio collect dataset --objects train --scenes 3 --wiggle 200 --out "$R/topface_paper" --seed 14 "${TOP[@]}" "${W[@]}"
.venv/bin/studio train --data "$R/paper_data" "$R/universe_data" "$R/topface_universe" "$R/topface_paper" \
  --init "$R/universe_u2.safetensors" --out "$R/universe_u3.safetensors" \
  --steps 2000 --batch 32 --lr 1.5e-4 --yaw-weight 2 --ckpt-every 250 --val-every 1000 --seed 23 \
  --precision bf16 --threads "${THREADS:-1}" --preload --fraction 0.7
# Session 9: u4. A round plug's Δψ is 0 (symmetry 0), so the controller never turns it and it
# meets the socket at its start's yaw offset (up to 40 deg), while its wiggle had stayed within
# +-15 deg (0.5 deg into the hole); the wiggle of round plugs now spans +-45 deg
# (sim.regions.WiggleRegion.round_yaw_rad). New wiggle data of that kind on every round
# training object (the paper's round pegs, the universe's, and 24 more of the round family),
# then u4 on everything.
[[ -f $R/objects_round_new/DONE ]] || {
  .venv/bin/studio objects generate --n 24 --seed 4000 --families round --out "$R/objects_round_new"
  touch "$R/objects_round_new/DONE"; }
mkdir -p "$R/objects_round"
for f in sim/library/train/round-peg-*.toml $(grep -l "^symmetry = 0" "$R"/objects_train/*.toml) "$R"/objects_round_new/*.toml; do
  ln -sf "$(realpath "$f")" "$R/objects_round/"; done
.venv/bin/studio collect dataset --objects "$R/objects_round" --scenes 3 --sweep 0 --wiggle 200 --out "$R/round_wiggle" \
  --seed 15 "${RAND[@]}" "${W[@]}"
.venv/bin/studio collect dataset --objects "$R/objects_round" --scenes 2 --sweep 0 --wiggle 150 --out "$R/round_topface" \
  --seed 16 "${RAND[@]}" --wiggle-rub-power 1 --wiggle-lift-to-move "${W[@]}"
.venv/bin/studio train --data "$R/paper_data" "$R/universe_data" "$R/topface_universe" "$R/topface_paper" \
  "$R/round_wiggle" "$R/round_topface" --init "$R/universe_u3.safetensors" --out "$R/universe_u4.safetensors" \
  --steps 2000 --batch 32 --lr 1.5e-4 --yaw-weight 2 --ckpt-every 250 --val-every 1000 --seed 24 \
  --precision bf16 --threads "${THREADS:-1}" --preload --fraction 0.7
# u5: u4 + 3000 more steps on the same data at a lower lr (u2 had been cut short at 3500 of
# its 6000 planned steps, and the training loss was still falling).
.venv/bin/studio train --data "$R/paper_data" "$R/universe_data" "$R/topface_universe" "$R/topface_paper" \
  "$R/round_wiggle" "$R/round_topface" --init "$R/universe_u4.safetensors" --out "$R/universe_u5.safetensors" \
  --steps 3000 --batch 32 --lr 1e-4 --yaw-weight 2 --ckpt-every 250 --val-every 1500 --seed 25 \
  --precision bf16 --threads "${THREADS:-1}" --preload --fraction 0.7
# Session 10 tried u6 = u5 + 2,500 steps on fresh data (new scenes of the paper objects, 100
# objects of a second universe, seed 5000, top-face and round wiggle; results/universe/run_u6.sh):
# 184/200 on validation against u5's 185, so u5 stayed the default. u6's data is kept and
# replayed by u9.
# u9 (session 16, the default since): u5 + 4000 steps on u6's data plus 180 objects of the
# wide universe (`--ranges wide`: pins to 55 mm plugs, gears, fits 0.05-2 mm, 3-35 mm deep;
# generator seeds 7000 and 7200, validation 7100); chosen on validation objects by
# results/universe/wide_u9/RULE.md (docs/RESULTS.md, "Session 16").
S=.venv/bin/studio
[[ -f $R/objects_u6/generate.json ]] || $S objects generate --n 200 --seed 5000 --out "$R/objects_u6"
[[ -f $R/objects_round6/generate.json ]] || $S objects generate --n 24 --seed 6000 --out "$R/objects_round6" --families round
mkdir -p "$R/objects_u6_100" "$R/objects_round_u6"
for f in $(ls "$R"/objects_u6/*.toml | sort | head -100); do ln -sf "$(realpath "$f")" "$R/objects_u6_100/"; done
for f in sim/library/train/round-peg-*.toml $(grep -l "^symmetry = 0" "$R"/objects_u6/*.toml) "$R"/objects_round6/*.toml; do
  ln -sf "$(realpath "$f")" "$R/objects_round_u6/"; done
TOP=(--sweep 0 --wiggle-rub-power 1 --wiggle-lift-to-move)
$S collect dataset --objects train --scenes 2 --sweep 500 --wiggle 200 --out "$R/u6_paper" --seed 31 "${RAND[@]}" "${W[@]}"
$S collect dataset --objects "$R/objects_u6_100" --scenes 2 --sweep 300 --wiggle 120 --out "$R/u6_universe" --seed 32 "${RAND[@]}" "${W[@]}"
$S collect dataset --objects "$R/objects_round_u6" --scenes 1 --sweep 0 --wiggle 200 --out "$R/u6_round" --seed 34 "${RAND[@]}" "${W[@]}"
$S collect dataset --objects "$R/objects_u6_100" --scenes 1 --wiggle 100 --out "$R/u6_topface" --seed 33 "${TOP[@]}" "${RAND[@]}" "${W[@]}"
$S collect dataset --objects "$R/objects_round_u6" --scenes 1 --wiggle 150 --out "$R/u6_round_topface" --seed 35 "${TOP[@]}" "${RAND[@]}" "${W[@]}"
[[ -f $R/objects_wide_val/generate.json ]] || $S objects generate --ranges wide --n 20 --seed 7100 --out "$R/objects_wide_val"
[[ -f $R/objects_wide/generate.json ]] || $S objects generate --ranges wide --n 150 --seed 7000 --out "$R/objects_wide"
[[ -f $R/objects_wide_gr/generate.json ]] || $S objects generate --ranges wide --n 30 --seed 7200 --out "$R/objects_wide_gr" --families gear,round
mkdir -p "$R/objects_wide_all"
for f in "$R"/objects_wide/*.toml "$R"/objects_wide_gr/*.toml; do ln -sf "$(realpath "$f")" "$R/objects_wide_all/"; done
# A few (object, scene) units of tight gears fail their goal registration (the scripted
# insertion jams); the collection reports them and keeps the rest, so go on past its rc.
# Since session 17 the registration tries three times, so fewer fail than when the shipped
# u9's data was collected: a rebuild trains on a few more units than u9 did.
$S collect dataset --objects "$R/objects_wide_all" --scenes 1 --sweep 300 --wiggle 150 --out "$R/d_wide" --seed 41 "${RAND[@]}" "${W[@]}" || true
$S collect dataset --objects "$R/objects_wide_all" --scenes 1 --wiggle 80 --out "$R/d_wide_topface" --seed 42 "${TOP[@]}" "${RAND[@]}" "${W[@]}" || true
$S train --data "$R/u6_paper" "$R/u6_universe" "$R/u6_topface" "$R/u6_round" "$R/u6_round_topface" "$R/d_wide" "$R/d_wide_topface" \
  --init "$R/universe_u5.safetensors" --out "$R/universe_u9.safetensors" \
  --steps 4000 --batch 32 --lr 1e-4 --yaw-weight 4 --ckpt-every 250 --val-every 2000 --seed 29 \
  --precision bf16 --threads "${THREADS:-1}" --fraction 0.9
# (the shipped u9 was trained from the shipped u5 file, whose config carries K = 32 samples
# per tick; a u5 trained here carries K = 8: set it with the session-11 choice, or evaluate
# with --samples 32)
