#!/bin/bash
# Session 12 (issue #12, #13): the exact commands behind every s12-* file here, in the order they
# ran. Binaries: /work/bin/kubi-s12a (the build of 51483cf's expert/collect code, reports
# ec71ddf-dirty) for the collections; /work/bin/kubi-s12b (51483cf's tree, also reports
# ec71ddf-dirty) for the evaluations. Both need `eval "$(cargo xtask env)"`.
set -e
COMMON="--width 448 --height 252 --hmd-width 360 --hmd-height 400 --vary-pace 0.2 --vary-head-lag 0.3 --perturb-m 0.015 --perturb-tau-s 0.6 --search-rad-s 0.6 --reaction-s 0.25 --vary-reaction 0.6"
# Session 9's two with-neck collections again, now with the reaction time, one after the other.
kubi collect --resume --robot collect-neck-a --episodes 110 --seed 1 $COMMON --out out/exp12/collect/neck_a
kubi collect --resume --robot collect-neck-b --episodes 110 --seed 3 --positions 0,1,2,3,4,5,6,7,$(seq -s, 0 43) $COMMON --out out/exp12/collect/neck_b
# What each episode's first frame shows (the table of session 12):
models/train/.venv/bin/python docs/results/experiment-cpu/s12-first-frames.py \
  out/exp9/collect/neck_a out/exp9/collect/neck_b out/exp12/collect/neck_a out/exp12/collect/neck_b

# ACT-only trainings beside cpu/s10_neck's gaze and neck nets (run C's recipe), two seeds at once.
cd models/train
DATA=../../out/exp12/collect/neck_a,../../out/exp12/collect/neck_b
BASE=../../out/exp10/gaze_shift05/checkpoint.pt   # = models/trained/cpu/s10_neck
T=".venv/bin/python -m kubi_train.train --data $DATA --size cpu --batch 16 --resume --threads 1 --log-every 50 --init $BASE --init-nets coarse,fine,neck --train-nets act --steps 3000 --lr 1e-3 --state-noise-gaze-px 4 --state-noise-neck-rad 0.02 --state-noise-consistent"
$T --out ../../out/exp12/act_D --seed 0 &    # -> models/trained/cpu/neck, policy 9e802227d9e8
$T --out ../../out/exp12/act_D1 --seed 1 &   # not evaluated
wait
cd ../..

EV="kubi eval --sim --policy neck --mode deterministic --seconds 25 --jobs 2 --config out/exp10/regression.toml"
# Validation placements (never used before): -> s12-neck-validation-trials.jsonl
$EV --models out/exp12/act_D/onnx --seeds 5000 --trials 1 --out out/exp12/eval/act_D-val
# Table I, pass by pass into one folder: -> s12-table1-neck-trials.jsonl, s12-table1-neck-gaze.jsonl.gz
$EV --models out/exp12/act_D/onnx --seeds 1001 --trials 1 --out out/exp12/eval/act_D-table1
$EV --models out/exp12/act_D/onnx --seeds 1002 --trials 1 --out out/exp12/eval/act_D-table1
$EV --models out/exp12/act_D/onnx --seeds 1001,1002 --trials 2 --out out/exp12/eval/act_D-table1

# The evaluation binary reproduces cpu/s10_neck's Table I lines (grid 2, 20), field for field:
kubi eval --sim --models models/trained/cpu/s10_neck --policy neck --mode deterministic --seconds 25 \
  --positions 2,20 --seeds 1001 --trials 1 --jobs 2 --config out/exp10/regression.toml --record none \
  --out out/exp12/eval/s10-same-binary

# Issue #13 (queued, not run in session 12), synchronous execution on session 11's latency setup (cpu/s10_neck):
# -> s12-latency-k<K>-sync-trials.jsonl
for k in 0 6 12 3; do
  kubi eval --sim --models models/trained/cpu/s10_neck --policy neck --mode deterministic --seconds 25 \
    --positions 0,1,2,3,4,5,6,7,12,20,27,32 --seeds 1001 --trials 1 --jobs 2 --record none \
    --reply-delay-steps $k --blend sync --out out/exp12/eval/latency-k$k-sync
done
