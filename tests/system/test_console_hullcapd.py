#!/usr/bin/python3
"""The serial console of hullcapd itself (the same firmware/src/console*
code as test_console_pty.py, wired to the running box): on a pseudo-terminal
driven by python3-pexpect, with the simulated board. Boot 1: show status /
show can from the live pipeline, set + save twice (slots A then B). The
newest slot is then corrupted as a torn write would leave it. Boot 2: the
console says it fell back, and the previous save is in force."""
import os
import shutil
import sys

try:
    import pexpect
except ImportError as e:  # pragma: no cover
    print("SKIPPED: python3-pexpect not installed:", e)
    sys.exit(77)

SRC = os.environ.get("HULLCAP_SOURCE_DIR", os.path.join(os.path.dirname(__file__), "..", ".."))
BIN = os.environ.get("HULLCAP_BIN_DIR", os.path.join(SRC, "build", "bin"))
TMP = os.environ.get("HULLCAP_TEST_TMP", "/tmp")
HULLCAPD = os.path.join(BIN, "hullcapd")
PROMPT = "hullcap> "


def boot(state):
    child = pexpect.spawn(HULLCAPD, ["--sim", "--sim-frames", "10", "--console", "-", "--state-dir", state,
                                     "--seconds", "120", "--quiet", "--can-log", os.path.join(TMP, "console_hullcapd.log")],
                          encoding="latin-1", timeout=90, dimensions=(40, 200))
    return child


def cmd(child, line, expect, what):
    child.send(line + "\r")
    try:
        child.expect(expect, timeout=30)
        child.expect_exact(PROMPT, timeout=30)
    except (pexpect.TIMEOUT, pexpect.EOF):
        print("FAIL: %s: typed %r, wanted %r; got %r" % (what, line, expect, child.before[-600:]))
        sys.exit(1)


def main():
    if not os.path.exists(HULLCAPD):
        print("SKIPPED: %s not built" % HULLCAPD)
        return 77
    state = os.path.join(TMP, "console_hullcapd_state")
    shutil.rmtree(state, ignore_errors=True)

    child = boot(state)
    child.expect("no saved configuration, using defaults")
    child.expect_exact(PROMPT)
    cmd(child, "show status", r"camera 0 .*\r\nOK\r\n", "show status from the pipeline")
    cmd(child, "show can", r"worst-case bus load at 25\.0 poses/s: 6\.1 %.*\r\nOK\r\n", "show can")
    # The box reads the CAN layout at start: the console says so (until the
    # eighth session it claimed the change was live).
    cmd(child, "set can.output_divider 2",
        r"can\.output_divider = 2 \(takes effect after restart\) \(not saved yet\)\r\nOK", "set")
    cmd(child, "save", r"saved \(generation 1\)\r\nOK", "save 1")
    cmd(child, "set voxel_mm 50", r"voxel_mm = 50.*\r\nOK", "set 2")
    cmd(child, "save", r"saved \(generation 2\)\r\nOK", "save 2")
    cmd(child, "set mode fast", r"ERR 4 setting:mode: expected one of obe\|full; nothing changed", "bad value")
    cmd(child, "get mode", r"mode = obe\r\nOK", "unchanged")
    child.terminate(force=True)

    # a torn write of the newest slot (B): only its first half reached the disk
    slot_b = os.path.join(state, "hullcap.conf.b")
    data = open(slot_b, "rb").read()
    with open(slot_b, "wb") as f:
        f.write(data[: len(data) // 2])

    child = boot(state)
    child.expect(r"loaded slot A generation 1 \(WARNING: fell back\); slot B unusable")
    child.expect_exact(PROMPT)
    cmd(child, "get can.output_divider", r"can\.output_divider = 2\r\nOK", "saved value after reboot")
    cmd(child, "get voxel_mm", r"voxel_mm = 40\r\nOK", "the torn save is not half-applied")
    cmd(child, "show status", r"WARNING: fell back", "show status says so")
    # The budgeted re-initialisation's setting: validated, and with voxel_mm
    # (both "takes effect after restart") applied by the console's restart.
    cmd(child, "set fit.init_iterations_per_frame 20000",
        r"ERR 4 [^\r\n]*fit\.init_iterations_per_frame[^\r\n]*nothing changed", "budget out of range")
    cmd(child, "set fit.init_iterations_per_frame 40",
        r"fit\.init_iterations_per_frame = 40 \(takes effect after restart\) \(not saved yet\)\r\nOK", "budget set")
    cmd(child, "set voxel_mm 50", r"voxel_mm = 50.*\r\nOK", "voxels set")
    cmd(child, "save", r"saved \(generation [0-9]+\)\r\nOK", "save 3")
    child.send("restart\r")
    try:
        child.expect(r"restarting\r\nOK", timeout=30)
        child.expect(r"Pipeline I: boot: 5 camera\(s\), 50 mm voxels", timeout=120)
        child.expect_exact(PROMPT, timeout=60)
    except (pexpect.TIMEOUT, pexpect.EOF):
        print("FAIL: restart: the new settings not applied; got %r" % child.before[-800:])
        return 1
    cmd(child, "get fit.init_iterations_per_frame", r"fit\.init_iterations_per_frame = 40\r\nOK", "budget after restart")
    child.terminate(force=True)
    print("hullcapd console: boot, set/save x2, torn newest slot, reboot falls back to the previous save, "
          "restart applies the restart settings: OK")
    return 0


if __name__ == "__main__":
    sys.exit(main())
