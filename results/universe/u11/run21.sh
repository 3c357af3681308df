#!/usr/bin/env bash
# Session 21: u11 = u9 + small parts in snug housings (--ranges wide-small) and large plugs
# (--ranges wide-large), with replay of the paper, standard and wide universes (RULE.md).
# Resumable: every step is skipped when its output is complete; re-run after any stop.
#   bash results/universe/u11/run21.sh            # objects, data, training, the rule's runs
set -euo pipefail
cd "$(dirname "$0")/../../.."
export MUJOCO_GL=egl PYTHONUNBUFFERED=1
S=.venv/bin/studio
R=${U11_RUNS:-/work/runs/u11}
O=results/universe/u11
RAND=(--object-colors random --cam-jitter-mm 1 --cam-jitter-deg 1)
W=(--workers 2)
mkdir -p $R
gen() { [[ -f $3/generate.json ]] || $S objects generate --n $1 --seed $2 --out $3 "${@:4}"; }
gen 60 9300 $R/objects_small --ranges wide-small
gen 40 9400 $R/objects_large --ranges wide-large
gen 60 1000 $R/objects_standard60          # the first 60 of u1-u6's training universe (replay)
gen 60 7000 $R/objects_wide60 --ranges wide  # the first 60 of u9's wide training universe (replay)
cp $R/objects_small/generate.json $O/generate_small.json; cp $R/objects_large/generate.json $O/generate_large.json
mkdir -p $R/objects_all
for d in small large standard60 wide60; do for f in $R/objects_$d/*.toml; do ln -sf "$(realpath $f)" $R/objects_all/; done; done
echo "objects done $(date)"
# collect resumes by itself (a unit with its DONE marker is skipped); a unit whose automatic
# goal registration fails is reported and left out, and the run goes on.
col() { $S collect dataset --out "$@" "${RAND[@]}" "${W[@]}" || echo "collection rc $?"; }
col $R/d_paper --objects train --scenes 2 --sweep 240 --wiggle 120 --seed 51
col $R/d_mix --objects $R/objects_all --scenes 1 --sweep 240 --wiggle 120 --seed 52
echo "collection done $(date)"
[[ -f $R/u11.DONE ]] || { $S train --data $R/d_paper $R/d_mix --init checkpoints/generalist.safetensors \
  --out $R/u11.safetensors --steps ${STEPS:-3000} --batch 32 --lr 1e-4 --yaw-weight 4 --ckpt-every 250 \
  --val-every 1500 --seed 31 --threads 2 --fraction 0.9 && touch $R/u11.DONE; }
echo "train done $(date)"
VAL=/work/runs/universe/objects_val
WVAL=/work/runs/wide/objects_val
[ -d $VAL ] || $S objects generate --n 20 --seed 2000 --out $VAL
[ -f $WVAL/generate.json ] || $S objects generate --ranges wide --n 20 --seed 7100 --out $WVAL
ev() {  # out objects trials seed extra...
  local out=$O/$1 objs=$2 n=$3 s=$4; shift 4
  [ -f $out.json ] && return 0
  $S eval --checkpoint $R/u11.safetensors --objects $objs --trials $n --seed $s --workers 2 --c2f damp_reversals=false "$@" \
      --json $out.json.tmp > $out.log 2>&1 && mv $out.json.tmp $out.json
}
for s in 0 1 2; do ev ext20val_u11_s$s results/external20/objects_val 10 $s; done
for s in 0 1 2; do ev procval_u11_s$s $VAL 5 $s; done
ev procval_c01_u11_s0 $VAL 5 0 --clearance-mm 0.1
ev wideval_u11_s0 $WVAL 5 0
echo "validation done $(date)"
