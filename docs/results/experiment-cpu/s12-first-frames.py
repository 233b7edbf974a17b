#!/usr/bin/env python3
"""Session 12: what each recorded episode's first camera frame shows (issue #12).

For every `episode-*.mcap` of the given collection folders: how long after the operator's first
command the first stereo frame was captured, and the neck pose in that frame (the rest pose is
yaw 0, pitch 0.55). Training (`kubi_train.recording`) drops the frames before the first command,
so the first frame here is the first a policy learns from. Needs the `mcap` package (the
training venv: `models/train/.venv/bin/python`).

    python s12-first-frames.py out/exp9/collect/neck_a out/exp9/collect/neck_b
"""
import glob
import json
import sys

import numpy as np
from mcap.reader import make_reader

REST_PITCH = 0.55


def first_frame(path):
    """(seconds from the first command to the first frame, its neck yaw, its pitch - rest, how
    many frames from the first command on show the neck at rest)."""
    first, neck, still = {}, None, 0
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(log_time_order=True):
            first.setdefault(channel.topic, message.log_time)
            if channel.topic == "/camera/info" and "/command" in first:
                n = json.loads(message.data)["neck"]
                neck = neck or n
                if abs(n["yaw"]) > 1e-3 or abs(n["pitch"] - REST_PITCH) > 1e-3:
                    break
                still += 1
    lag = (first["/camera/info"] - first["/command"]) / 1e9
    return lag, neck["yaw"], neck["pitch"] - REST_PITCH, still


def main(folders):
    for folder in folders:
        rows = np.array([first_frame(p) for p in sorted(glob.glob(f"{folder}/episode-*.mcap"))])
        if not len(rows):
            print(f"{folder}: no episodes")
            continue
        lag, yaw, pitch, still = rows[:, 0], np.abs(rows[:, 1]), rows[:, 2], rows[:, 3]
        at_rest = int(np.sum(still > 0))
        print(f"{folder}: {len(rows)} episodes; first frame {lag.min():.2f}-{lag.max():.2f} s "
              f"(median {np.median(lag):.2f}) after the first command; neck there |yaw| median "
              f"{np.median(yaw):.3f} (max {yaw.max():.3f}) rad, pitch - rest median "
              f"{np.median(pitch):+.3f} (max {pitch.max():+.3f}) rad; {at_rest} start at the rest pose, "
              f"with {int(still.min())}-{int(still.max())} frames there (median {np.median(still):.0f})")


if __name__ == "__main__":
    main(sys.argv[1:])
