#!/bin/bash
# Session 13 (issues #12, #13): the exact commands behind every s13-* file here, in the order
# they ran (out/exp12/pipeline13.sh on this machine). Binaries: /work/bin/kubi-s12b (Table I's
# fourth pass, the binary of the first three) and /work/bin/kubi-s13a (the build of 4676d5e:
# smoothness metrics, --inject-latency-ms, --blend lerobot). Both need `eval "$(cargo xtask env)"`.
set -e
C="--config out/exp10/regression.toml"   # robot = "regression", listen tcp/127.0.0.1:0

# #12: Table I's fourth pass (seed 1002 trial 1), resuming session 12's folder:
# -> s12-table1-neck-trials.jsonl (176 lines), s12-table1-neck-gaze.jsonl.gz
/work/bin/kubi-s12b eval --sim --policy neck --mode deterministic --seconds 25 --jobs 2 $C \
  --models out/exp12/act_D/onnx --seeds 1001,1002 --trials 2 --out out/exp12/eval/act_D-table1

K=/work/bin/kubi-s13a
M=models/trained/cpu/neck     # 9e802227d9e8, = out/exp12/act_D/onnx
P=0,1,2,3,4,5,6,7,12,20,27,32 # the probe cells: 0-7 out of the rest view, 12, 20, 27, 32 in it
# #13: deterministic, K frames of reply delay, three ways of executing chunks:
# -> s13-latency-det-k<K>-<blend>-trials.jsonl
for k in 0 6 12 3 2; do for b in ensemble sync lerobot; do
  $K eval --sim --models $M --policy neck --mode deterministic --seconds 25 --positions $P \
    --seeds 1001 --trials 1 --jobs 2 $C --reply-delay-steps $k --blend $b \
    --out out/exp13/lat-det-k$k-$b
done; done
# #12: the no-neck model's first Table I pass again, for its gaze lines (Fig. 6):
# -> s13-no-neck-pass1-trials.jsonl (identical to its s10 lines), s13-no-neck-pass1-gaze.jsonl.gz
$K eval --sim --models models/trained/cpu/no_neck --policy no_neck --mode deterministic --seconds 25 \
  --seeds 1001 --trials 1 --jobs 2 $C --out out/exp13/no_neck-pass1
# #12: the scripted expert (the oracle) on Table I's 176 trials: -> s13-expert-table1-trials.jsonl
$K eval --sim --oracle --policy oracle --mode deterministic --seconds 25 --seeds 1001,1002 --trials 2 \
  --jobs 2 $C --record failures --out out/exp13/expert-table1
# #13: deployed (real time, one robot at a time), latency injected into the served replies:
# -> s13-latency-dep-<ms>ms-j<J>-trials.jsonl
for lat in "0 0" "200 30"; do set -- $lat
  $K eval --sim --models $M --policy neck --mode deployed --seconds 25 --positions $P \
    --seeds 1001 --trials 1 --jobs 1 $C --inject-latency-ms $1 --inject-jitter-ms $2 \
    --out out/exp13/lat-dep-$1ms-j$2
done
# The report of the committed models from the committed files: -> s13-report/
docs/results/experiment-cpu/s13-report.sh
