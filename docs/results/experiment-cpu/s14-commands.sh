#!/bin/bash
# Session 14 (issues #13, #12, #14): the exact commands behind every s14-* file here, in the
# order they ran (out/exp14/pipeline14*.sh on this machine). Binary /work/bin/kubi-s13a (the
# build of 4676d5e, session 13's latency binary), which needs `eval "$(cargo xtask env)"`.
set -e
C="--config out/exp10/regression.toml"   # robot = "regression", listen tcp/127.0.0.1:0
K=/work/bin/kubi-s13a
M=models/trained/cpu/neck     # 9e802227d9e8
P=0,1,2,3,4,5,6,7,12,20,27,32 # the probe cells
# #13: K = 2 (67 ms), three ways of executing chunks -> s14-latency-det-k2-<blend>-trials.jsonl
for b in ensemble sync lerobot; do
  $K eval --sim --models $M --policy neck --mode deterministic --seconds 25 --positions $P \
    --seeds 1001 --trials 1 --jobs 2 $C --reply-delay-steps 2 --blend $b --out out/exp13/lat-det-k2-$b
done
# #14: the control loop's jitter, three runs back to back (docs/benchmarks.md, session 14)
for i in 1 2 3; do cargo bench -p kubi-robot --features test-support --bench control_jitter; done
# #13: kubi's executor at 200 ms (K = 6) on Table I's 176 trials -> s14-table1-k6-ensemble-trials.jsonl
$K eval --sim --models $M --policy neck --mode deterministic --seconds 25 --seeds 1001,1002 --trials 2 \
  --jobs 2 $C --reply-delay-steps 6 --blend ensemble --out out/exp14/table1-k6-ensemble
# #12: the scripted expert's remaining Table I trials (resumes session 13's folder)
# -> s13-expert-table1-trials.jsonl
$K eval --sim --oracle --policy oracle --mode deterministic --seconds 25 --seeds 1001,1002 --trials 2 \
  --jobs 2 $C --record failures --out out/exp13/expert-table1
