#!/usr/bin/python3
"""Host side of the emulated board's end-to-end test (issue 7, test 3).

hullcapd captured the studio's frames through vivid's loop and sent joint
angles on vcan0; can-utils' candump recorded them and check_can_log.py
decoded them with the DBC (python-can + canmatrix) into DECODED.csv. Here
each decoded pose is paired with the ground-truth frame it was computed
from, measured, not guessed:

  - the feed logs the CLOCK_MONOTONIC time it queued every frame ("frame n
    pose p t_ns T" per tick), so frame k was on the vivid output from its
    first tick q_k until the first tick of the next frame q_k+1;
  - hullcapd stamps a pose group with its frame set's capture time t (the
    V4L2 buffer timestamps, the same clock), carried in the status frame;
  - vivid shows a queued frame on the capture side 45-80 ms later (facts),
    so a set captured at t in [q_k + M, q_k+1) showed frame k for sure (M,
    the margin, 250 ms by default, the feed's lockstep margin); a set captured
    within M after a switch may show either frame: it is left out and
    counted ("ambiguous"). In lockstep (vivid-feed --lockstep-can) the feed
    holds frame k until the box has processed a set captured at >= q_k + M,
    so every motion frame gets at least one unambiguous pose, in order.

Then the pairs go to `hullcap-board vivid-feed --posture-error` (the project's
body model: the paper's posture error, mean distance between corresponding
mesh vertices). With --host-eval CSV (`hullcap eval --csv` of the same
sequence on the host: the same fitting, each frame once) the host's error on
exactly the paired frames is printed beside the box's. The obe-mode goal
(<= 20 mm) is judged unless --measure-only.
Prints "TRACK-CHECK ..." lines; exit 0 unless a judged check failed.
"""
import argparse
import bisect
import csv
import math
import statistics
import subprocess
import sys


def load_feed(path):
    """Segments of constant frame: [(frame, pose, first tick ns, next frame's first tick ns)]."""
    ticks = []
    with open(path) as f:
        for line in f:
            p = line.split()
            if len(p) >= 6 and p[0] == "frame":
                ticks.append((int(p[1]), int(p[3]), int(p[5])))
    segments = []
    for frame, pose, t in ticks:
        if segments and segments[-1][0] == frame:
            continue
        if segments:
            segments[-1][3] = t
        segments.append([frame, pose, t, None])
    if segments:
        segments[-1][3] = 1 << 62
    return segments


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
    ap.add_argument("--margin-ms", type=float, default=250.0,
                    help="a set captured this soon after a frame switch may show either frame (left out)")
    ap.add_argument("--cameras-mask", type=int, default=0x1f, help="pair only groups carved from these cameras")
    ap.add_argument("--host-eval", help="hullcap eval --csv of the same sequence on the host (per-frame errors)")
    ap.add_argument("--until", type=float, default=1e18,
                    help="the first fault (s): the figures are given for the groups before it and for all")
    a = ap.parse_args()

    try:
        segments = load_feed(a.feed_log)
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
    tracked, fewer_cameras = [], 0
    for r in rows:
        if int(float(r["tracking_state"])) not in (3, 4):  # tracking, degraded
            continue
        if int(float(r["cameras_ok"])) != a.cameras_mask:
            # Carved from fewer cameras than the host's eval uses: not the
            # same input (an incomplete frame set or a fault).
            fewer_cameras += 1
            continue
        vals = [float(r[n]) if r[n] not in ("", "nan") else math.nan for n in dof_names]
        if any(math.isnan(v) for v in vals):
            continue
        tracked.append((float(r["timestamp_s"]), vals))
    print(f"TRACK-CHECK groups INFO {len(rows)} decoded groups, tracking_state counts {states}, "
          f"{len(tracked)} tracked with all 32 DOF from all cameras ({fewer_cameras} tracked from fewer cameras left out)")

    starts = [sg[2] * 1e-9 for sg in segments]
    margin = a.margin_ms * 1e-3
    pairs, ambiguous, empty_room, before_feed = [], 0, 0, 0
    for t, v in tracked:
        i = bisect.bisect_right(starts, t) - 1
        if i < 0:
            before_feed += 1
            continue
        frame, pose, q0, q1 = segments[i]
        if t < q0 * 1e-9 + margin:
            ambiguous += 1
            continue
        if pose < 0 or pose not in truth:
            empty_room += 1
            continue
        pairs.append((frame, pose, t, v))

    def angle_err(vals, ref):
        errs = []
        for i in angular:
            d = (vals[i] - ref[i] + 180.0) % 360.0 - 180.0
            errs.append(abs(d))
        return sum(errs) / len(errs)

    motion_segments = [sg for sg in segments if sg[1] >= 0]
    shown = [sg[1] for sg in motion_segments]
    jumps = [abs(b - a_) for a_, b in zip(shown, shown[1:])]
    print(f"TRACK-CHECK feed INFO {len(motion_segments)} motion frames shown in turn (largest step between "
          f"consecutive frames: {max(jumps) if jumps else 0} poses), margin M = {a.margin_ms:.0f} ms")
    if not pairs:
        # Not enough data is not a pass: it is reported as not checked (the
        # emulated box may process too few frame sets on a loaded machine).
        print(f"TRACK-CHECK posture NOT-CHECKED no tracked group with all 32 DOF captured >= M after a motion "
              f"frame was queued ({len(rows)} groups decoded, {ambiguous} ambiguous, {empty_room} on the empty room)")
        return 0
    def posture(subset, path):
        """The paper's posture error of these pairs (the project's body model)."""
        with open(path, "w") as f:
            f.write("# decoded 32 DOF then truth 32 DOF (deg; root mm), one pair per line\n")
            for _, p, _, v in subset:
                f.write(" ".join(f"{x:.4f}" for x in v) + " " + " ".join(f"{x:.4f}" for x in truth[p]) + "\n")
        out = subprocess.run([a.tool, "vivid-feed", "--posture-error", path, "--per-pair"], capture_output=True,
                             text=True)
        if out.returncode != 0:
            return None, out.stderr.strip()
        lines = out.stdout.strip().splitlines()
        per_pair.clear()
        per_pair.extend(float(l.split()[3]) for l in lines if l.startswith("pair "))
        summary = [l for l in lines if l.startswith("posture-error:")][0]
        return float(summary.split("mean ")[1].split()[0]), summary

    per_pair = []
    with open(a.pairs + ".index", "w") as f:
        f.write("# per pair: feed frame, truth pose index, capture time s\n")
        for fr, p, t, _ in pairs:
            f.write(f"{fr} {p} {t:.6f}\n")
    ang = [angle_err(v, truth[p]) for _, p, _, v in pairs]
    root = [math.dist(v[:3], truth[p][:3]) for _, p, _, v in pairs]
    poses_paired = [p for _, p, _, _ in pairs]
    distinct = sorted(set(poses_paired))
    per_frame = {p: poses_paired.count(p) for p in distinct}
    before = [x for x in pairs if x[2] < a.until]
    print(f"TRACK-CHECK pairing INFO {len(pairs)} pairs ({len(before)} before the first fault) over {len(distinct)} "
          f"distinct truth poses ({min(distinct)}..{max(distinct)}; pose groups per frame {min(per_frame.values())}-"
          f"{max(per_frame.values())}), {ambiguous} ambiguous (captured < M after a switch) left out, "
          f"{empty_room} on the empty room, {before_feed} before the feed's log")
    print(f"TRACK-CHECK angles INFO mean angle error {statistics.mean(ang):.2f} deg (median "
          f"{statistics.median(ang):.2f}), root position error mean {statistics.mean(root):.1f} mm")
    mean_mm, text = posture(pairs, a.pairs)
    if mean_mm is None:
        print(f"TRACK-CHECK posture FAIL {a.tool} vivid-feed --posture-error: {text}")
        return 1
    print(f"{text} (all pairs)")
    errors_all = list(per_pair)
    host = {}
    if a.host_eval:
        with open(a.host_eval) as f:
            for r in csv.DictReader(f):
                host[int(r["frame"])] = float(r["error_mm"])
    with open(a.pairs + ".errors", "w") as f:
        f.write("# capture_s truth_pose box_mm host_eval_mm\n")
        for (fr, p, t, _), e in zip(pairs, errors_all):
            f.write(f"{t:.3f} {p} {e:.2f} {host.get(p, float('nan')):.2f}\n")
    # The first run of continuous tracking: pairs up to the first group that
    # was lost or re-initializing after tracking began (the box then starts
    # from a fresh search, the host's eval never lost track here).
    first_loss = next((float(r["timestamp_s"]) for r in rows
                       if pairs and float(r["timestamp_s"]) > pairs[0][2]
                       and int(float(r["tracking_state"])) not in (3, 4)), 1e18)
    run1 = [(x, e) for x, e in zip(pairs, errors_all) if x[2] < first_loss]
    if run1 and host and all(x[1] in host for x, _ in run1):
        print(f"TRACK-CHECK continuous INFO up to the box's first tracking loss ({len(run1)} pairs, truth poses "
              f"{run1[0][0][1]}..{run1[-1][0][1]}): the box {statistics.mean(e for _, e in run1):.2f} mm, the host's "
              f"eval on the same frames {statistics.mean(host[x[1]] for x, _ in run1):.2f} mm")
    if before and len(before) < len(pairs):
        mean_before, text_before = posture(before, a.pairs + ".before")
        print(f"{text_before} (before the first fault)")
    if host:
        for label, subset in (("all pairs", pairs), ("before the first fault", before)):
            ps = [p for _, p, _, _ in subset]
            if not ps:
                continue
            if all(p in host for p in ps):
                box_mm = mean_mm if subset is pairs else posture(subset, a.pairs + ".before")[0]
                print(f"TRACK-CHECK host-eval INFO {label}: the host's eval (same fitting, every frame once) on "
                      f"the same frames, same weights: {statistics.mean(host[p] for p in ps):.2f} mm "
                      f"(each frame once: {statistics.mean(host[p] for p in set(ps)):.2f} mm; all {len(host)} "
                      f"frames of the sequence: {statistics.mean(host.values()):.2f} mm); the box: {box_mm:.2f} mm "
                      f"over {len(ps)} pairs")
            else:
                print(f"TRACK-CHECK host-eval NOT-CHECKED {a.host_eval} lacks some of the paired frames")
    if len(pairs) < a.min_pairs:
        print(f"TRACK-CHECK posture NOT-CHECKED mean posture error {mean_mm:.1f} mm over only {len(pairs)} pairs "
              f"(fewer than {a.min_pairs}: not enough to judge the goal <= {a.goal_mm:.0f} mm)")
        return 0
    if a.measure_only:
        print(f"TRACK-CHECK posture MEASURED mean posture error {mean_mm:.1f} mm over {len(pairs)} pairs "
              f"({len(distinct)} frames) against the obe goal <= {a.goal_mm:.0f} mm: reported, not asserted, "
              f"because under software emulation vivid drops frames and the box may re-initialise from a "
              f"partial set, which spreads single runs (docs/emulated-board.md); the host-eval line gives "
              f"the same fitting on the same frames")
        return 0
    ok = mean_mm <= a.goal_mm
    print(f"TRACK-CHECK posture {'PASS' if ok else 'FAIL'} mean posture error {mean_mm:.1f} mm over {len(pairs)} "
          f"pairs (goal <= {a.goal_mm:.0f} mm, obe mode; at least {a.min_pairs} pairs)")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
