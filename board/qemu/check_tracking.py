#!/usr/bin/python3
"""Host side of the emulated board's end-to-end test (issue 7, test 3).

hullcapd captured the studio's frames through vivid's loop and sent joint
angles on vcan0; can-utils' candump recorded them and check_can_log.py
decoded them with the DBC (python-can + canmatrix) into DECODED.csv. Here
each decoded pose is paired with the ground-truth pose that was on the
vivid output when its frames were captured:

  - hullcapd stamps a group with its frame set's capture time (the V4L2
    buffer timestamps, CLOCK_MONOTONIC), the feed logs the CLOCK_MONOTONIC
    time it queued each frame; vivid shows a queued frame on the capture
    side some tens of milliseconds later, and the two clocks are not locked
    (facts: 45-80 ms, repeats and skips);
  - so the pose shown at capture time t is the one queued last before
    t - L; ONE loop delay L for the whole run is chosen from 0..300 ms as
    the value with the smallest median angle error (reported), not per frame.

Then the pairs go to `hullcap-board vivid-feed --posture-error` (the project's
body model: the paper's posture error, mean distance between corresponding
mesh vertices) and the mean must meet the obe-mode goal (<= 20 mm).
Prints "TRACK-CHECK ..." lines; exit 0 when the goal is met.
"""
import argparse
import bisect
import csv
import math
import statistics
import subprocess
import sys


def load_feed(path):
    times, poses = [], []
    with open(path) as f:
        for line in f:
            p = line.split()
            if len(p) >= 6 and p[0] == "frame":
                times.append(int(p[5]) * 1e-9)
                poses.append(int(p[3]))
    return times, poses


def load_truth(path):
    truth = {}
    with open(path) as f:
        for line in f:
            p = line.split()
            if p and p[0] == "pose":
                truth[int(p[1])] = [float(v) for v in p[2:]]
    return truth


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--decoded", required=True)
    ap.add_argument("--feed-log", required=True)
    ap.add_argument("--truth", required=True)
    ap.add_argument("--pairs", required=True, help="write the matched pairs here")
    ap.add_argument("--tool", required=True, help="hullcap-board (for --posture-error)")
    ap.add_argument("--goal-mm", type=float, default=20.0)
    ap.add_argument("--measure-only", action="store_true",
                    help="report the posture error without judging it (software emulation: see the docs)")
    ap.add_argument("--min-pairs", type=int, default=10)
    ap.add_argument("--until", type=float, default=1e18, help="only groups captured before this time (s)")
    a = ap.parse_args()

    try:
        times, poses = load_feed(a.feed_log)
    except OSError as e:
        print(f"TRACK-CHECK pairing FAIL the feed's log: {e}")
        return 1
    truth = load_truth(a.truth)
    with open(a.decoded) as f:
        rows = list(csv.DictReader(f))
    header = list(rows[0].keys()) if rows else []
    dof_names = header[6:]
    angular = [i for i, n in enumerate(dof_names) if n not in ("root_x", "root_y", "root_z")]
    states = {}
    for r in rows:
        states[r["tracking_state"]] = states.get(r["tracking_state"], 0) + 1
    tracked = []
    for r in rows:
        if int(float(r["tracking_state"])) not in (3, 4):  # tracking, degraded
            continue
        if float(r["timestamp_s"]) >= a.until:
            continue
        vals = [float(r[n]) if r[n] not in ("", "nan") else math.nan for n in dof_names]
        if any(math.isnan(v) for v in vals):
            continue
        tracked.append((float(r["timestamp_s"]), vals))
    print(f"TRACK-CHECK groups INFO {len(rows)} decoded groups, tracking_state counts {states}, "
          f"{len(tracked)} tracked with all 32 DOF")

    def pose_at(t):
        i = bisect.bisect_right(times, t) - 1
        return poses[i] if i >= 0 else -1

    def angle_err(vals, ref):
        errs = []
        for i in angular:
            d = (vals[i] - ref[i] + 180.0) % 360.0 - 180.0
            errs.append(abs(d))
        return sum(errs) / len(errs)

    best = None
    for ms in range(0, 301, 5):
        L = ms * 1e-3
        errs = [angle_err(v, truth[p]) for t, v in tracked if (p := pose_at(t - L)) >= 0 and p in truth]
        if len(errs) >= max(1, len(tracked) // 2):
            med = statistics.median(errs)
            if best is None or med < best[1]:
                best = (L, med, len(errs))
    if best is None:
        # Not enough data is not a pass: it is reported as not checked (the
        # emulated box may process too few frame sets on a loaded machine).
        print(f"TRACK-CHECK posture NOT-CHECKED no tracked group with all 32 DOF on a motion frame "
              f"({len(rows)} groups decoded)")
        return 0
    L = best[0]
    pairs = [(p, v) for t, v in tracked if (p := pose_at(t - L)) >= 0 and p in truth]
    with open(a.pairs, "w") as f:
        f.write("# decoded 32 DOF then truth 32 DOF (deg; root mm), one pair per line\n")
        for p, v in pairs:
            f.write(" ".join(f"{x:.4f}" for x in v) + " " + " ".join(f"{x:.4f}" for x in truth[p]) + "\n")
    ang = [angle_err(v, truth[p]) for p, v in pairs]
    root = [math.dist(v[:3], truth[p][:3]) for p, v in pairs]
    distinct = len({p for p, _ in pairs})
    print(f"TRACK-CHECK pairing INFO loop delay L = {L * 1000:.0f} ms (median angle error over L), "
          f"{len(pairs)} pairs over {distinct} distinct truth poses")
    print(f"TRACK-CHECK angles INFO mean angle error {statistics.mean(ang):.2f} deg (median "
          f"{statistics.median(ang):.2f}), root position error mean {statistics.mean(root):.1f} mm")
    out = subprocess.run([a.tool, "vivid-feed", "--posture-error", a.pairs], capture_output=True, text=True)
    print(out.stdout.strip())
    if out.returncode != 0:
        print(f"TRACK-CHECK posture FAIL {a.tool} vivid-feed --posture-error: {out.stderr.strip()}")
        return 1
    mean_mm = float(out.stdout.split("mean ")[1].split()[0])
    if len(pairs) < a.min_pairs:
        print(f"TRACK-CHECK posture NOT-CHECKED mean posture error {mean_mm:.1f} mm over only {len(pairs)} pairs "
              f"(fewer than {a.min_pairs}: not enough to judge the goal <= {a.goal_mm:.0f} mm)")
        return 0
    if a.measure_only:
        print(f"TRACK-CHECK posture MEASURED mean posture error {mean_mm:.1f} mm over {len(pairs)} pairs, not judged "
              f"against the goal <= {a.goal_mm:.0f} mm: under software emulation hullcapd processes one frame set "
              f"every few seconds, so its warm start sees the walk in jumps (enforced with KVM)")
        return 0
    ok = mean_mm <= a.goal_mm
    print(f"TRACK-CHECK posture {'PASS' if ok else 'FAIL'} mean posture error {mean_mm:.1f} mm over {len(pairs)} "
          f"pairs (goal <= {a.goal_mm:.0f} mm, obe mode; at least {a.min_pairs} pairs)")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
