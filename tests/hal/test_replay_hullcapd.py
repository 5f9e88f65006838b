#!/usr/bin/env python3
"""The box tracking from video files: a studio render of the linear walk
(five cameras, 30 empty-scene frames first) -> `hullcap y4m` -> .y4m videos
-> hullcapd --offline with five `replay:DIR?camera=K&rate=fast` cameras (as
fast as the box processes, no frame set dropped, hullcapd stops by itself
when the videos have ended and the last set is processed: nothing here
depends on how fast the machine is) -> CAN log -> `hullcap decode` -> root
position against the studio's ground truth. Checks the states the box goes
through (background learned, tracking, each recording ended), that every
motion frame became a pose group, and that the decoded root trajectory
matches the truth (median horizontal error, frames aligned by the CAN
timestamps). docs/recording-and-replay.md."""
import csv
import os
import statistics
import subprocess
import sys

BIN = os.environ.get("HULLCAP_BIN_DIR", "build/bin")
TMP = os.path.join(os.environ.get("HULLCAP_TEST_TMP", "/tmp"), "replay_hullcapd")
HULLCAP = os.path.join(BIN, "hullcap")
HULLCAPD = os.path.join(BIN, "hullcapd")
CAMERAS = 5
EMPTY = 30
FRAMES = 40


def run(cmd, timeout=300):
    r = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=timeout)
    return r.returncode, r.stdout


def fail(message, output=""):
    print("FAIL:", message)
    if output:
        print(output[-4000:])
    sys.exit(1)


def main():
    for b in (HULLCAP, HULLCAPD):
        if not os.access(b, os.X_OK):
            print("SKIPPED:", b, "not built")
            return 77
    os.makedirs(TMP, exist_ok=True)
    studio, videos, log, poses = (os.path.join(TMP, n) for n in ("studio", "videos", "joint.log", "poses.csv"))
    rc, out = run([HULLCAP, "studio", "--sequence", "linear_walk", "--frames", str(FRAMES), "--empty", str(EMPTY),
                   "--out", studio])
    if rc != 0:
        fail("hullcap studio exit %d" % rc, out)
    rc, out = run([HULLCAP, "y4m", "--studio", studio, "--empty", str(EMPTY), "--out", videos])
    if rc != 0 or "%d empty + %d frames per camera" % (EMPTY, FRAMES) not in out:
        fail("hullcap y4m exit %d" % rc, out)
    specs = ",".join("replay:%s?camera=%d&rate=fast" % (videos, k) for k in range(CAMERAS))
    # --offline: lossless and it ends with the input; --seconds only bounds a
    # hang (it is never reached: the run takes a few seconds).
    rc, out = run([HULLCAPD, "--cameras", specs, "--calibration", os.path.join(studio, "rig.rig"), "--learn-frames",
                   str(EMPTY), "--offline", "--seconds", "300", "--can-log", log], timeout=400)
    if rc != 0:
        fail("hullcapd exit %d" % rc, out)
    for needle in ["background learned from %d frame sets" % EMPTY, "learn-background -> tracking",
                   "offline: every recording has ended and is processed"] + [
            "replay:%s?camera=%d&rate=fast: recording ended" % (videos, k) for k in range(CAMERAS)]:
        if needle not in out:
            fail("hullcapd output lacks %r" % needle, out)
    rc, out = run([HULLCAP, "decode", log, "--csv", poses, "--quiet"])
    if rc != 0:
        fail("hullcap decode exit %d" % rc, out)
    groups = list(csv.DictReader(open(poses)))
    rows = [r for r in groups if r["tracking_state"] in ("tracking", "initializing")
            and r["root_x_mm"] and int(r["cameras_ok"]) == (1 << CAMERAS) - 1]
    truth = list(csv.DictReader(open(os.path.join(studio, "ground_truth.csv"))))
    # Lossless: one pose group per motion frame, none dropped.
    if len(groups) != FRAMES:
        fail("%d pose groups on CAN for %d motion frames (a set dropped or invented)" % (len(groups), FRAMES), out)
    if len(rows) < FRAMES - 2:
        fail("only %d poses with all cameras while tracking (of %d motion frames)" % (len(rows), FRAMES), out)
    # Replay stamps frame i of a video at start + i * 40 ms, so the CAN
    # timestamps give each pose's frame relative to the first pose; the
    # first pose's own frame (sets dropped while the first fit ran) is the
    # one offset searched (poses past the end of the truth are left out,
    # at most a fifth of them).
    t0 = float(rows[0]["timestamp_s"])
    rel = [round((float(r["timestamp_s"]) - t0) / 0.04) for r in rows]
    best = None
    for offset in range(0, FRAMES // 2):
        errors = []
        for r, i in zip(rows, rel):
            f = i + offset
            if f >= len(truth):
                break
            dx = float(r["root_x_mm"]) - 1000 * float(truth[f]["root_x"])
            dy = float(r["root_y_mm"]) - 1000 * float(truth[f]["root_y"])
            errors.append((dx * dx + dy * dy) ** 0.5)
        if len(errors) >= max(5, 0.8 * len(rows)):
            m = statistics.median(errors)
            if best is None or m < best[0]:
                best = (m, offset, max(errors))
    if best is None:
        fail("poses span more frames than the video holds", out)
    print("replay -> hullcapd: %d poses with all %d cameras (frames %s); root xy error median %.1f mm, max %.1f mm "
          "(first pose at motion frame %d)" % (len(rows), CAMERAS, rel, best[0], best[2], best[1]))
    if best[0] > 60.0:
        fail("root position median error %.1f mm > 60 mm" % best[0])
    print("PASS")
    return 0


if __name__ == "__main__":
    sys.exit(main())
