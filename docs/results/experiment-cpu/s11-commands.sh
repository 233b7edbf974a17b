#!/bin/bash
# Session 11 (issue #12, #13): the exact commands behind every s11-* file here, in the order they
# ran. Data: session 9's recordings out/exp9/collect/neck_a,neck_b (220 episodes, this machine
# only); base checkpoint: out/exp10/gaze_shift05/checkpoint.pt (= models/trained/cpu/neck).
# Binaries: /work/bin/kubi-s10 (session 10's, reports a9345b0-dirty) for the Table I pass and
# the ACT/oracle-neck evaluations; /work/bin/kubi-s11a (a26c60d's tree, reports 8625a3d-dirty)
# for the latency sweep and the deployed run. Both need `eval "$(cargo xtask env)"`.
set -e
DATA=../../out/exp9/collect/neck_a,../../out/exp9/collect/neck_b
BASE=../../out/exp10/gaze_shift05/checkpoint.pt
T="python -m kubi_train.train --data $DATA --size cpu --batch 16 --resume --threads 1 --log-every 50"

# Table I's fourth pass (seed 1002 trial 1): s10-table1.sh run again (it skips done trials).

# ACT-only trainings (cd models/train). A and B: 3000 more steps of cpu/neck's ACT.
$T --out ../../out/exp11/act_A --init $BASE --train-nets act --steps 3000 --lr 3e-4 \
   --state-noise-gaze-px 1 --state-noise-neck-rad 0.005                       # policy 38c6f412bc6f
$T --out ../../out/exp11/act_B --init $BASE --train-nets act --steps 3000 --lr 3e-4 \
   --state-noise-gaze-px 4 --state-noise-neck-rad 0.02                        # policy 85b10f158fcd
# C: a new ACT (seed 0, cpu/neck's recipe) with the consistent neck noise.
$T --out ../../out/exp11/act_C --init $BASE --init-nets coarse,fine,neck --train-nets act \
   --steps 3000 --lr 1e-3 --state-noise-gaze-px 4 --state-noise-neck-rad 0.02 \
   --state-noise-consistent                                                   # policy eb078cb22a21
cd ../..

# Their first Table I pass (A stopped after 18 trials, B after 14, C whole):
for m in act_A act_B act_C; do
  /work/bin/kubi-s10 eval --sim --models out/exp11/$m/onnx --policy neck --mode deterministic \
    --seconds 25 --seeds 1001 --trials 1 --jobs 2 --config out/exp10/regression.toml \
    --out out/exp11/eval/$m-pass1
done
# -> s11-act-finetune-low-noise-trials.jsonl (A), s11-act-finetune-same-noise-trials.jsonl (B),
#    s11-act-consistent-noise-trials.jsonl (C)

# The expert's neck with cpu/neck's gaze and ACT on the in-view cells of the first pass (stopped
# after 25 of 36) -> s11-oracle-neck-inview-trials.jsonl
/work/bin/kubi-s10 eval --sim --models models/trained/cpu/neck --policy neck --oracle-neck \
  --mode deterministic --seconds 25 --seeds 1001 --trials 1 --jobs 1 --config out/exp10/regression.toml \
  --positions 12,20,27,32,8,9,10,11,13,14,15,16,17,18,19,21,22,23,24,25,26,28,29,30,31,33,34,35,36,37,38,39,40,41,42,43 \
  --out out/exp11/eval/oracle-neck-inview

# Issue #13: latency K frames, both blends -> s11-latency-k$K-$BLEND-trials.jsonl
for K in 0 6 12 3; do for BLEND in ensemble lerobot-merge; do
  /work/bin/kubi-s11a eval --sim --models models/trained/cpu/neck --policy neck --mode deterministic \
    --seconds 25 --positions 0,1,2,3,4,5,6,7,12,20,27,32 --seeds 1001 --trials 1 --jobs 2 \
    --reply-delay-steps $K --blend $BLEND --out out/exp11/eval/latency-k$K-$BLEND
done; done

# The deployed mode, one robot at a time -> s11-deployed-probe-{trials.jsonl,gaze.jsonl.gz}
/work/bin/kubi-s11a eval --sim --models models/trained/cpu/neck --policy neck --mode deployed \
  --seconds 25 --positions 0,1,2,3,4,5,6,7,12,20,27,32 --seeds 1001 --trials 1 --jobs 1 \
  --config out/exp10/regression.toml --out out/exp11/eval/deployed-probe
