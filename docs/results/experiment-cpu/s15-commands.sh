#!/bin/bash
# Session 15 (issue #12): the exact commands behind every s15-* file here, in the order they
# ran. Evaluation binary /work/bin/kubi-s13a (the build of 4676d5e, the binary of sessions
# 13–14's runs), which needs `eval "$(cargo xtask env)"`.
set -e
C="--config out/exp10/regression.toml"   # robot = "regression", listen tcp/127.0.0.1:0
K=/work/bin/kubi-s13a
M=models/trained/cpu/neck     # 9e802227d9e8
# The scripted expert's last 9 Table I trials (resumes sessions 13-14's folder)
# -> s13-expert-table1-trials.jsonl (now 176 lines)
$K eval --sim --oracle --policy oracle --mode deterministic --seconds 25 --seeds 1001,1002 --trials 2 \
  --jobs 2 $C --record failures --out out/exp13/expert-table1
# Table I in the deployed mode: real time, the model served in process over loopback Zenoh,
# one robot at a time (nothing else ran on the machine but editors, git and a few seconds of a
# niced `duplicates` scan)
# -> s15-deployed-table1-neck-trials.jsonl
$K eval --sim --models $M --policy neck --mode deployed --seconds 25 --seeds 1001,1002 --trials 2 \
  --jobs 1 $C --out out/exp15/deployed-table1-neck
# Lockstep collection against real time, this tree's build (docs/design/lockstep-collection.md)
# -> /tmp/<run>/episodes.jsonl, committed as s15-collect-{lockstep-a,lockstep-b,real-time}-episodes.jsonl
cargo build -p kubi
for run in lkA lkB; do
  ./target/debug/kubi collect --episodes 2 --seed 5 --positions 2,20 --out /tmp/$run --resume
done
./target/debug/kubi collect --episodes 2 --seed 5 --positions 2,20 --out /tmp/rtA --resume --real-time
