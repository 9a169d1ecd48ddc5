#!/usr/bin/env bash
# Tables 4-6 on held-out object instances, through the honest pipeline (docs/results.md
# "Tables 4-6 on held-out instances"). Run from the repository root, after
# `bash scripts/setup.sh`:   bash scripts/heldout_tables.sh [RUNS_DIR]
# Paired scenes: each command runs seeds 0..299 (bottle 0-99, bowl 100-199, ball 200-299;
# Table 6: one block of 100 per object), so every model and hand sees the same scenes and
# the same held-out instance (instance = 1001 + seed mod 20).
set -euo pipefail
export MUJOCO_GL=egl OMP_NUM_THREADS=1
R=${1:-runs}
N=${TRIALS:-100}
PY=${PYTHON:-.venv/bin/python}
E="$PY -m eyegrasp.cli eval --workers 2 --no-images --no-progress --trials $N --instances heldout"
TRAIN="bottle,bowl,ball"
UNSEEN="spray_bottle,sock_ball,doll"
MESHES="jar,salad_bowl,lemon"
OBJ=()
if [ -f assets/meshes/objects.toml ]; then
  OBJ=(--objects-file assets/meshes/objects.toml); UNSEEN="$UNSEEN,$MESHES"
fi
for h in two_finger five_finger; do
  # the networks retrained on the instances (docs/results.md says which), the centroid baseline
  case $h in two_finger) MODELS="min_pnet obb centroid";; five_finger) MODELS="cnn obb centroid";; esac
  for m in $MODELS; do
    $E --objects $TRAIN --hands $h --models $m --detector learned --run-dir $R/h100_${h}_${m}
  done
  $E --objects $TRAIN --hands $h --models oracle --detector ground_truth --run-dir $R/h100_${h}_oracle
  if [ $h = two_finger ]; then
    # ablation: Min-PNet's grasps as the network predicts them (the paper's plain regression):
    # no rim refinement of the inside (bowl) grasp, no axis refinement of the bottle's
    NR=$R/norefine.toml
    cp configs/sim_cell.toml $NR && printf '\n[services.predictor.options]\nrefine_inside = false\nrefine_side = false\n' >> $NR
    $E --config $NR --objects $TRAIN --hands $h --models min_pnet --detector learned --run-dir $R/h100_${h}_min_pnet_norefine
  fi
  # the oracle-perception ablation: the network with the sim's segmentation as detector
  $E --objects $TRAIN --hands $h --models default --detector ground_truth --run-dir $R/h100_${h}_gtperception
  # clutter: three distractors around the object (instances of the other classes, boxes, cans, mugs)
  $E --objects $TRAIN --hands $h --models default --detector learned --distractors 3 --run-dir $R/h100_${h}_clutter
  $E --objects $TRAIN --hands $h --models oracle --detector ground_truth --distractors 3 --run-dir $R/h100_${h}_clutter_oracle
  # Table 6: objects out of training (the catalogue's stand-ins and the generated meshes)
  $E --objects $UNSEEN "${OBJ[@]}" --hands $h --models default --detector learned --run-dir $R/h100_${h}_unseen
  $E --objects $UNSEEN "${OBJ[@]}" --hands $h --models oracle --detector ground_truth --run-dir $R/h100_${h}_unseen_oracle
  # ... and with the sim's segmentation as detector: the networks given the object and its class
  $E --objects $UNSEEN "${OBJ[@]}" --hands $h --models default --detector ground_truth --run-dir $R/h100_${h}_unseen_gtperception
  # ... and asked to pick "any" object (the only one on the table): the class the detector
  # reports picks the model, the generic `other` model for what it calls `other`
  $E --objects $UNSEEN "${OBJ[@]}" --hands $h --models default --detector learned --pick any --run-dir $R/h100_${h}_unseen_any
  # class `other`: held-out boxes, cans and mugs (seeds 0-299, one block of 100 per object)
  $E --objects box,can,mug --hands $h --models default --detector learned --run-dir $R/h100_${h}_other
  $E --objects box,can,mug --hands $h --models oracle --detector ground_truth --run-dir $R/h100_${h}_other_oracle
done
$PY scripts/t100_tables.py $R --prefix h100 --out docs/results/heldout
