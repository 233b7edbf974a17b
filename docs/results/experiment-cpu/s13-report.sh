#!/bin/bash
# Session 13 (issue #12): the report (Table I, Fig. 5, Fig. 6, failure classes, training curves)
# of the committed models, built only from the per-trial files committed beside this script, by
# the experiment's own report stage (`python -m kubi_train.report`). Writes s13-report/.
#   with neck:    s12-table1-neck-trials.jsonl (176 trials, models/trained/cpu/neck 9e802227d9e8)
#                 + s12-table1-neck-gaze.jsonl.gz
#   without neck: s10-table1-no-neck-trials.jsonl (176, models/trained/cpu/no_neck 62010caf03ce)
#                 + s13-no-neck-pass1-gaze.jsonl.gz (its first pass again, for Fig. 6) if present
#   expert:       s13-expert-table1-trials.jsonl (the oracle on Table I's plan; session 13 ran
#                 its first 27: seed 1001 trial 0, grid 0-26), else
#                 expert-oracle-deterministic-trials.jsonl (44, session 7's scene: rest pitch 0.66)
# Training curves: each model's training_metrics.json (the with-neck one logs its ACT-only
# training; its gaze and neck nets are session 10's).
set -e
here=$(cd "$(dirname "$0")" && pwd)
repo=$(cd "$here/../../.." && pwd)
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
put() { # row file [gaze.gz]
  mkdir -p "$tmp/eval/$1/deterministic"
  cp "$here/$2" "$tmp/eval/$1/deterministic/trials.jsonl"
  if [ -n "$3" ] && [ -f "$here/$3" ]; then
    gzip -dc "$here/$3" > "$tmp/eval/$1/deterministic/gaze.jsonl"
  fi
}
put neck s12-table1-neck-trials.jsonl s12-table1-neck-gaze.jsonl.gz
put no_neck s10-table1-no-neck-trials.jsonl s13-no-neck-pass1-gaze.jsonl.gz
if [ -f "$here/s13-expert-table1-trials.jsonl" ]; then
  put expert s13-expert-table1-trials.jsonl
else
  put expert expert-oracle-deterministic-trials.jsonl
fi
for v in neck no_neck; do
  mkdir -p "$tmp/train/$v"
  cp "$repo/models/trained/cpu/$v/training_metrics.json" "$tmp/train/$v/metrics.json"
done
py="$repo/models/train/.venv/bin/python"
[ -x "$py" ] || py=python3
(cd "$repo/models/train" && "$py" -m kubi_train.report "$tmp")
mkdir -p "$here/s13-report"
for f in report.md report.json fig5_heatmaps.png fig6_gaze_error.png training_curves.png; do
  [ -f "$tmp/$f" ] && cp "$tmp/$f" "$here/s13-report/$f"
done
# The report names the folder it read: say where the files really came from.
sed -i "s|$tmp|docs/results/experiment-cpu (assembled by s13-report.sh)|g" "$here/s13-report/report.md"
echo "wrote $here/s13-report"
