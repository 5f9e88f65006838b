#!/usr/bin/python3
"""hullcapd's log lines on its serial console (a pseudo-terminal in raw
mode, driven by python3-pexpect, with the simulated board): while the
technician has half a command typed, camera 1 is unplugged and plugged back
(log lines from the capture thread). Every byte the box wrote to the
terminal is checked: no bare LF anywhere (raw mode: a bare LF is a
staircase on a serial terminal), each log line starts on a cleared line
("\\r\\x1b[K") and ends CRLF, the half-typed line is redrawn after it, and
finishing the command runs it as typed (the log did not break it)."""
import io
import os
import re
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "support"))
from hullcap_test import HULLCAPD, TMP, require_modules  # noqa: E402

pexpect = require_modules("pexpect", package="python3-pexpect")
PROMPT = "hullcap> "
failures = []


def check(cond, what):
    print(("ok   " if cond else "FAIL ") + what)
    if not cond:
        failures.append(what)


def main():
    if not os.path.exists(HULLCAPD):
        print("SKIPPED: %s not built" % HULLCAPD)
        return 77
    raw = io.BytesIO()
    # Camera 1 away from 2 s to 5 s after the box first tracks (not after
    # start: a loaded machine may take longer than that to learn the
    # background): "lost", then "streaming again". Every step below waits for
    # what the box does (log lines, the prompt), never for the clock;
    # --seconds only bounds a hang.
    child = pexpect.spawn(HULLCAPD, ["--sim", "--sim-frames", "10", "--learn-frames", "15", "--console", "-",
                                     "--seconds", "300", "--sim-fault", "1:2:5", "--sim-fault-from", "tracking",
                                     "--can-log", os.path.join(TMP, "console_log_hullcapd.log")],
                          timeout=240, dimensions=(40, 200))
    child.logfile_read = raw
    try:
        child.expect_exact(PROMPT.encode())
        # Half a command, no Enter; then wait for the camera log lines.
        child.send(b"show sta")
        child.expect(rb"Camera W: virtual:1: lost[^\r\n]*\r\n")
        child.expect(rb"Camera I: virtual:1: streaming again[^\r\n]*\r\n")
        # Back to tracking once a set with camera 1 is processed.
        child.expect(rb"Pipeline I: state degraded -> tracking[^\r\n]*\r\n")
        child.expect_exact((PROMPT + "show sta").encode())
        child.send(b"tus\r")
        child.expect(rb"camera 1 virtual:1: [^\r\n]*reconnected [1-9][^\r\n]*\r\n")  # more than once when a loaded machine also stalls it
        child.expect(rb"\r\nOK\r\n")
        child.expect_exact(PROMPT.encode())
    except (pexpect.TIMEOUT, pexpect.EOF) as e:
        got = raw.getvalue()
        # The whole session, for the reason (which expected line never came).
        with open(os.path.join(TMP, "console_log_hullcapd.session"), "wb") as f:
            f.write(got)
        print("FAIL: console session: %s (%d bytes, whole session in %s); last bytes %r"
              % (type(e).__name__, len(got), os.path.join(TMP, "console_log_hullcapd.session"), got[-3000:]))
        child.terminate(force=True)
        return 1
    child.kill(15)  # SIGTERM: clean shutdown
    child.expect(pexpect.EOF, timeout=30)
    child.close()
    out = raw.getvalue()
    # The part written while the console was in raw mode: from the banner on.
    start = out.find(b"hullcap console.")
    check(start >= 0, "banner seen")
    tty_out = out[start:]
    bare = [m.start() for m in re.finditer(rb"(?<!\r)\n", tty_out)]
    check(not bare, "no bare LF in %d bytes written to the console (first at %s: %r)"
          % (len(tty_out), bare[:1], tty_out[max(0, (bare or [0])[0] - 60):(bare or [0])[0] + 5]))
    log_lines = list(re.finditer(rb"\[ *[0-9]+\.[0-9]+\] [A-Za-z]+ [DIWE]: [^\r\n]*(\r\n)?", tty_out))
    check(len(log_lines) >= 4, "log lines on the console (%d)" % len(log_lines))
    leads = [tty_out[max(0, m.start() - 4):m.start()] for m in log_lines]
    check(all(lead.endswith(b"\r\x1b[K") or lead.endswith(b"\r\n") for lead in leads),
          "every log line starts on a cleared line (\\r ESC[K) or right after the one before (%r)"
          % [lead for lead in leads if not (lead.endswith(b"\r\x1b[K") or lead.endswith(b"\r\n"))][:3])
    check(all(m.group(1) == b"\r\n" for m in log_lines), "every log line ends CRLF")
    lost = tty_out.find(b"virtual:1: lost")
    after = tty_out[lost:]
    check(lost >= 0 and re.search(rb"\r\n\r" + re.escape(PROMPT.encode()) + rb"show sta\x1b\[K", after) is not None,
          "the half-typed line is redrawn under the log line")
    check(b"state tracking -> degraded" in tty_out and b"state degraded -> tracking" in tty_out,
          "state changes logged on the console")
    check(child.exitstatus == 0, "SIGTERM: clean exit 0 (got %r, signal %r)" % (child.exitstatus, child.signalstatus))
    if failures:
        print("%d check(s) failed" % len(failures))
        return 1
    print("console log: CRLF, above the typed line, which survives: OK")
    return 0


if __name__ == "__main__":
    sys.exit(main())
