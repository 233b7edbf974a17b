#!/usr/bin/env bash
# RSS of the running kubi processes every 60 s.
while true; do
  for pid in $(pgrep -f "kubi(-s17b?)? (collect|eval)"); do
    echo "$(date +%T) pid=$pid $(tr '\0' ' ' < /proc/$pid/cmdline | cut -c1-40) rss_kb=$(awk '/VmRSS/{print $2}' /proc/$pid/status 2>/dev/null)"
  done
  echo "$(date +%T) no_neck_eps=$(wc -l < out/exp16/collect/no_neck/episodes.jsonl) neck_trials=$(wc -l < out/exp16/eval/neck/deterministic/trials.jsonl) no_neck_trials=$(cat out/exp16/eval/no_neck/deterministic/trials.jsonl 2>/dev/null | wc -l)"
  sleep 60
done
