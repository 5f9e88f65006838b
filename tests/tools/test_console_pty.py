#!/usr/bin/python3
"""The serial console tested as a person uses it: the box's console code
(`hullcap console-sim`, the same firmware/src/console* hullcapd runs) on a
pseudo-terminal driven by python3-pexpect, typing commands and editing keys
(backspace, arrows, Home, history, Tab), saving, restarting, a corrupted
store, garbage. Then the same console on a pty of its own (--device pty)
opened like a serial port."""
import os
import re
import shutil
import subprocess
import sys
import termios
import time
import tty

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "support"))
from hullcap_test import BIN, HULLCAP, SRC, TMP, require_modules  # noqa: E402

pexpect = require_modules("pexpect", package="python3-pexpect")
PROMPT = "hullcap> "

steps = 0


def step(child, keys, expect, what):
    """Type `keys`, wait for the regex `expect` (then the prompt)."""
    global steps
    child.send(keys)
    try:
        child.expect(expect, timeout=10)
        child.expect_exact(PROMPT, timeout=10)
    except (pexpect.TIMEOUT, pexpect.EOF):
        print("FAIL: %s: typed %r, wanted %r; got %r" % (what, keys, expect, child.before))
        sys.exit(1)
    steps += 1


def main():
    if not os.path.exists(HULLCAP):
        print("SKIPPED: %s not built" % HULLCAP)
        return 77
    cfg = os.path.join(TMP, "console_pty_config")
    shutil.rmtree(cfg, ignore_errors=True)
    child = pexpect.spawn(HULLCAP, ["console-sim", "--config-dir", cfg], encoding="latin-1", timeout=10,
                          dimensions=(40, 200))
    child.expect("no saved configuration, using defaults")
    child.expect_exact(PROMPT)

    step(child, "help\r", r"set KEY VALUE.*\r\nOK\r\n", "help")
    step(child, "help set\r", r"can\.bitrate +int 125000\.\.1000000 bit/s", "help set lists ranges and units")
    step(child, "show config\r", r"voxel_mm +\S+ 40 +\[int 25\.\.60 mm\]", "show config")
    step(child, "get can.bitrate\r", r"can\.bitrate = 500000\r\nOK", "get")
    # backspace over a typo
    step(child, "get modX\x7fe\r", r"mode = obe\r\nOK", "backspace")
    # left arrow x4, insert, then Enter anywhere in the line
    step(child, "get voxl_mm\x1b[D\x1b[D\x1b[D\x1b[De\r", r"voxel_mm = 40\r\nOK", "left arrow + insert")
    # Home, type the command in front, End
    step(child, " can.fd\x1b[Hget\x1b[F\r", r"can\.fd = off\r\nOK", "Home/End")
    # history: up twice = "get voxel_mm"
    step(child, "\x1b[A\x1b[A\r", r"voxel_mm = 40\r\nOK", "history up")
    # Tab completion of command, sub-word and key
    step(child, "sh\tcal\t\r", r"calibration file: .*\r\nOK", "Tab completes show calibration")
    step(child, "get can.bit\t\r", r"can\.bitrate = 500000\r\nOK", "Tab completes a key")
    # out-of-range value, unknown command, garbage: ERR and nothing changed
    step(child, "set voxel_mm 10\r", r"ERR 4 setting:voxel_mm: out of range: int 25\.\.60 mm; nothing changed", "range")
    step(child, "frobnicate\r", r"ERR 1 unknown command 'frobnicate'", "unknown command")
    step(child, "set mode \xff\xfe\x1f\r", r"ERR 8 line contained byte 0xff", "binary garbage")
    step(child, "x" * 300 + "\r", r"ERR 7 line longer than 256 characters", "overlong line")
    step(child, "get voxel_mm\r", r"voxel_mm = 40\r\nOK", "nothing changed")
    # change, save, restart: the setting survives
    step(child, "set voxel_mm 30\r", r"voxel_mm = 30 \(takes effect after restart\) \(not saved yet\)\r\nOK", "set")
    step(child, "restart\r", r"ERR 6 unsaved changes would be lost", "restart refuses with unsaved changes")
    step(child, "save\r", r"saved \(generation 1\)\r\nOK", "save")
    child.send("restart\r")
    child.expect(r"restarting\r\nOK")
    child.expect(r"loaded slot A generation 1")
    child.expect_exact(PROMPT)
    step(child, "get voxel_mm\r", r"voxel_mm = 30\r\nOK", "setting survives restart")
    step(child, "set can.base_id 0x200\r", r"can\.base_id = 0x200", "set hex")
    step(child, "save\r", r"saved \(generation 2\)", "save to slot B")
    # corrupt the newest slot from outside: the console says it fell back
    with open(os.path.join(cfg, "hullcap.conf.b"), "r+b") as f:
        f.seek(30)
        f.write(b"#")
    child.send("restart\r")
    child.expect(r"loaded slot A generation 1 \(WARNING: fell back\); slot B unusable: .*crc mismatch")
    child.expect_exact(PROMPT)
    step(child, "get can.base_id\r", r"can\.base_id = 0x100\r\nOK", "previous save in force")
    step(child, "get voxel_mm\r", r"voxel_mm = 30\r\nOK", "previous save in force (2)")
    step(child, "show status\r", r"WARNING: fell back", "show status says so")
    step(child, "factory-reset\r", r"all settings at their defaults, saved\r\nOK", "factory-reset")
    step(child, "get voxel_mm\r", r"voxel_mm = 40\r\nOK", "defaults after factory-reset")
    step(child, "record start\r", r"recording to ", "record start")
    step(child, "record start\r", r"ERR 6 record: already recording", "record start twice")
    step(child, "record stop\r", r"recording stopped\r\nOK", "record stop")
    step(child, "background learn\r", r"learning the background from 200 frames", "background learn")
    child.terminate(force=True)
    print("pexpect console: %d steps OK" % steps)

    # The console on a pseudo-terminal of its own, opened like a serial port.
    proc = subprocess.Popen([HULLCAP, "console-sim", "--device", "pty", "--config-dir", cfg],
                            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stderr.readline()
        m = re.search(r"console on (/dev/pts/\d+)", line)
        if not m:
            print("FAIL: console-sim --device pty printed %r" % line)
            return 1
        fd = os.open(m.group(1), os.O_RDWR | os.O_NOCTTY)
        tty.setraw(fd)
        os.write(fd, b"get mode\r")
        got = b""
        deadline = time.time() + 10
        while time.time() < deadline and b"mode = obe\r\nOK" not in got:
            try:
                got += os.read(fd, 4096)
            except BlockingIOError:
                time.sleep(0.05)
        os.close(fd)
        if b"mode = obe\r\nOK" not in got:
            print("FAIL: pty device: got %r" % got)
            return 1
        print("pty device %s: OK" % m.group(1))
    finally:
        proc.kill()
        proc.wait()
    return 0


if __name__ == "__main__":
    sys.exit(main())
