#!/bin/sh
# The emulated board's tests, run by /init inside the VM. Settings come from
# the kernel command line (environment variables):
#   hullcap_tests    space- or comma-separated list: v4l2 can loop faults
#   hullcap_seconds  capture length of the streaming tests (default 4)
# Output: one "HULLCAP-TEST <name> PASS|FAIL|SKIP <detail>" line per test and
# a final "HULLCAP-RESULT PASS|FAIL passed=N failed=N skipped=N".
# Files for the host (candump logs, hullcapd logs, dmesg) go to /share/out.
out=/share/out
mkdir -p $out
seconds=${hullcap_seconds:-4}
tests=$(echo "${hullcap_tests:-v4l2 can loop faults}" | tr ',' ' ')
passed=0; failed=0; skipped=0
mark() {  # mark NAME PASS|FAIL|SKIP detail...
  name=$1; verdict=$2; shift 2
  echo "HULLCAP-TEST $name $verdict $*"
  case $verdict in PASS) passed=$((passed+1));; FAIL) failed=$((failed+1));; *) skipped=$((skipped+1));; esac
}
has() { command -v "$1" >/dev/null 2>&1; }
wants() { case " $tests " in *" $1 "*) return 0;; esac; return 1; }
now() { cut -d' ' -f1 /proc/uptime; }

# ---- drivers ---------------------------------------------------------------
# Five vivid instances, one capture node each (/dev/video0..4), "Webcam"
# input: the plain capture test.
vivid_webcam() {
  modprobe vivid n_devs=5 node_types=0x1,0x1,0x1,0x1,0x1 vid_cap_nr=0,1,2,3,4
}
# Five vivid instances with an HDMI capture node (/dev/video0..4) and an HDMI
# output node (/dev/video10..14) each: the loop that feeds rendered frames.
vivid_loop() {
  modprobe vivid n_devs=5 node_types=0x101,0x101,0x101,0x101,0x101 \
    num_inputs=1,1,1,1,1 input_types=0x3,0x3,0x3,0x3,0x3 \
    num_outputs=1,1,1,1,1 output_types=0x1,0x1,0x1,0x1,0x1 \
    vid_cap_nr=0,1,2,3,4 vid_out_nr=10,11,12,13,14
}
wait_nodes() {  # wait_nodes /dev/videoA ... : devtmpfs creates them async
  for n in 1 2 3 4 5 6 7 8 9 10 11 12 13 14 15 16 17 18 19 20; do
    ok=1; for d in "$@"; do [ -e "$d" ] || ok=0; done
    [ $ok = 1 ] && return 0; sleep 0.1
  done
  return 1
}
can_up() {
  modprobe can && modprobe can_raw && modprobe vcan || return 1
  /sbin/ip link add dev vcan0 type vcan 2>/dev/null
  /sbin/ip link set vcan0 up
}

# Large socket receive buffers: candump, starved under software emulation,
# must not lose frames (SocketCAN drops on a full receive queue).
echo 8388608 > /proc/sys/net/core/rmem_max
echo 8388608 > /proc/sys/net/core/rmem_default
t0=$(now)
if can_up; then
  mark drivers-can PASS "vcan0 up mtu=$(cat /sys/class/net/vcan0/mtu)"
else
  mark drivers-can FAIL "modprobe can/can_raw/vcan or ip link failed"
fi

# ---- test 1: V4L2 capture from five vivid nodes -----------------------------
# The project's V4L2 backend (hullcap-board v4l2-check: hal's V4L2 camera
# source, mmap streaming, the box's own frame-set grouper) captures from the
# five nodes at once and asserts its four checks; v4l2-ctl (not our code)
# then streams the same nodes as a cross-check of the VM itself.
if wants v4l2; then
  if vivid_webcam && wait_nodes /dev/video0 /dev/video1 /dev/video2 /dev/video3 /dev/video4; then
    if has hullcap-board && hullcap-board v4l2-check --help >/dev/null 2>&1; then
      # vivid's five instances run free (not in phase, unlike a box's
      # cameras): the share of complete sets is measured (MEASURED, with each
      # camera's phase), not judged. Under software emulation
      # (hullcap_accel=tcg) vivid's generator threads also fall behind, and
      # the capture loop runs late: the driver's own frame drops and sets
      # older than the one before are then measured too; everything else is
      # asserted.
      emu_flags="--min-complete 0"
      [ "${hullcap_accel:-tcg}" = kvm ] || emu_flags="$emu_flags --allow-driver-drops --allow-out-of-order-sets"
      hullcap-board v4l2-check --devices /dev/video0,/dev/video1,/dev/video2,/dev/video3,/dev/video4 \
        --width 640 --height 480 --fps 25 --frames $((seconds * 25)) $emu_flags > $out/v4l2-check.log 2>&1
      check_status=$?
      sed 's/^/  /' $out/v4l2-check.log
      verdict=PASS; detail=""
      for c in frame-size timestamps-monotonic frame-sets-grouped no-buffer-lost; do
        line=$(grep "^V4L2CHECK $c: " $out/v4l2-check.log)
        case "$line" in
          "V4L2CHECK $c: PASS"*) detail="$detail $c=PASS";;
          "") verdict=FAIL; detail="$detail $c=MISSING";;
          *) verdict=FAIL; detail="$detail $c=FAIL";;
        esac
      done
      grep -q "^V4L2CHECK RESULT: PASS" $out/v4l2-check.log || verdict=FAIL
      [ $check_status = 0 ] || verdict=FAIL
      mark v4l2-check $verdict "project V4L2 backend, 5 nodes 640x480 YUYV 25fps, $((seconds * 25)) frames each:$detail (exit $check_status)"
    else
      mark v4l2-check FAIL "hullcap-board has no v4l2-check"
    fi
    # Cross-check with v4l2-ctl on all five.
    ok=1; detail=""
    for i in 0 1 2 3 4; do
      v4l2-ctl -d /dev/video$i --set-fmt-video=width=640,height=480,pixelformat=YUYV --set-parm=25 >/dev/null 2>&1 || ok=0
    done
    count=$((seconds * 25))
    for i in 0 1 2 3 4; do
      v4l2-ctl -d /dev/video$i --stream-mmap=4 --stream-count=$count --stream-to=/tmp/cap$i.raw --verbose \
        >/tmp/cap$i.log 2>&1 &
    done
    wait
    for i in 0 1 2 3 4; do
      size=$(stat -c %s /tmp/cap$i.raw 2>/dev/null || echo 0)
      frames=$((size / 614400))
      [ "$size" = $((count * 614400)) ] || ok=0
      # The driver's sequence numbers as v4l2-ctl saw them (not our code):
      # gaps there are the driver's own drops.
      gaps=$(sed -n 's/.*[Ss]eq[a-z]* *: *\([0-9][0-9]*\).*/\1/p' /tmp/cap$i.log |
             awk 'NR > 1 && $1 > prev + 1 {g += $1 - prev - 1} {prev = $1} END {print (NR ? g + 0 : "n/a")}')
      detail="$detail video$i=${frames}f,seq-gaps=$gaps"
      rm -f /tmp/cap$i.raw
      [ $i = 0 ] && cp /tmp/cap0.log $out/v4l2-ctl-video0.log
    done
    if [ $ok = 1 ]; then mark v4l2-ctl PASS "cross-check: 640x480 YUYV 25fps$detail"; else mark v4l2-ctl FAIL "cross-check:$detail"; fi
    rmmod vivid
  else
    mark v4l2-ctl FAIL "vivid did not load or nodes missing"
  fi
fi

# ---- test 2: CAN pose cycle recorded by candump -----------------------------
# The project's SocketCAN backend (hullcap can-demo: the project's encoder
# and hal::open_socketcan) sends the pose cycle on vcan0; can-utils' candump
# records it; the host decodes the recording with the DBC (check_can_log.py).
if wants can; then
  if has hullcap-board && hullcap-board can-demo --help >/dev/null 2>&1; then
    candump -L vcan0 > $out/can-demo.candump.log 2>/dev/null &
    dump=$!
    sleep 0.3
    if hullcap-board can-demo --iface vcan0 --frames $((seconds * 25)) --rate 25 \
         --truth $out/can-demo.truth.csv > $out/can-demo.stdout 2>&1; then
      sleep 1; kill $dump; wait $dump 2>/dev/null
      lines=$(wc -l < $out/can-demo.candump.log)
      mark can-demo PASS "project SocketCAN sender on vcan0, candump recorded $lines frames (decoded on the host)"
    else
      kill $dump; wait $dump 2>/dev/null
      mark can-demo FAIL "hullcap can-demo --iface vcan0 failed: $(tail -1 $out/can-demo.stdout)"
    fi
  else
    mark can-demo SKIP "hullcap-board has no can-demo"
  fi
fi

# ---- test 3 (plumbing): vivid's loop, byte for byte --------------------------
caps=/dev/video0,/dev/video1,/dev/video2,/dev/video3,/dev/video4
outs=/dev/video10,/dev/video11,/dev/video12,/dev/video13,/dev/video14
loop_setup() {  # load vivid with the loop and set its controls; 0 when ready
  vivid_loop && wait_nodes /dev/video0 /dev/video1 /dev/video2 /dev/video3 /dev/video4 \
    /dev/video10 /dev/video11 /dev/video12 /dev/video13 /dev/video14 || return 1
  for i in 0 1 2 3 4; do
    # osd_text_mode=2: no on-screen text over the looped frames.
    v4l2-ctl -d /dev/video$i -c loop_video=1,osd_text_mode=2 || return 1
  done
}
if wants loop; then
  if ! has hullcap-board; then
    mark loop-pattern SKIP "hullcap-board (vivid-feed) not built"
  elif loop_setup; then
    # The writer first (it sets 1280x720p25 DV timings on both sides), then
    # v4l2-ctl captures 25 frames per node; each must equal a written frame.
    rm -f /tmp/feed-ready
    hullcap-board vivid-feed --pattern --out $outs --capture $caps --seconds 120 \
      --ready-file /tmp/feed-ready >/tmp/feed-pattern.log 2>&1 &
    feed=$!
    for n in $(seq 50); do [ -e /tmp/feed-ready ] && break; sleep 0.1; done
    pids=""
    for i in 0 1 2 3 4; do
      (v4l2-ctl -d /dev/video$i --set-fmt-video=width=640,height=480,pixelformat=YUYV &&
       v4l2-ctl -d /dev/video$i --stream-mmap=4 --stream-count=25 --stream-to=/tmp/loop$i.raw) >/tmp/loopcap$i.log 2>&1 &
      pids="$pids $!"
    done
    wait $pids
    # Stop the writer only now: streaming off makes the capture show noise.
    kill $feed; wait $feed; feed_status=$?
    ok=1; detail=""
    for i in 0 1 2 3 4; do
      line=$(hullcap-board vivid-feed --check-capture /tmp/loop$i.raw --camera $i) || ok=0
      detail="$detail video$i:$(echo "$line" | sed 's/.*: //; s/warm-up /warmup=/; s/ frames /,f=/; s/ exact /,exact=/; s/ repeats /,rep=/; s/ skipped /,skip=/')"
      rm -f /tmp/loop$i.raw
    done
    [ $feed_status = 0 ] || ok=0
    cp /tmp/feed-pattern.log $out/feed-pattern.log
    if [ $ok = 1 ]; then mark loop-pattern PASS "byte-exact$detail"; else mark loop-pattern FAIL "feed=$feed_status$detail"; fi
    rmmod vivid
  else
    mark loop-pattern FAIL "vivid loop set-up failed"
  fi
fi

# ---- tests 3 and 4: hullcapd on vivid's loop, then faults --------------------
# One hullcapd run (its start-up and background learning cost ~30 s under
# software emulation, so both tests share it):
#  3. The studio's frames (rendered on the host into /share/in/frames) go
#     into the output nodes; hullcapd captures them from the capture nodes
#     with the project's V4L2 backend, learns the background from the empty
#     room (held until it has), then tracks the walk in lockstep: the feed
#     shows each motion frame until hullcapd's status frames on vcan0 say it
#     processed a set captured well after the frame was queued (emulated
#     hullcapd processes about one frame set a second, so a fixed slow
#     motion would make its tracker see jumps); joint angles go out on
#     vcan0; candump records them; the host pairs each pose with the frame
#     it was computed from and compares with the ground truth.
#  4. Then, still running: vcan0 down and up again; camera 1's stream stops
#     (vivid drops every buffer: percentage_of_dropped_buffers=100) and resumes; camera 2's
#     device is removed (vivid's disconnect control: the node goes away until
#     every file handle is closed, then comes back). hullcapd must report the
#     degraded state on CAN and in its log, recover, and exit 0 on SIGTERM.
cam_specs=v4l2:/dev/video0,/dev/video1,/dev/video2,/dev/video3,/dev/video4
motion_s=${hullcap_motion_seconds:-60}
# hullcap_repeat=K: the old fixed slow motion instead of the lockstep.
if [ -n "${hullcap_repeat:-}" ]; then pace="--repeat $hullcap_repeat"; else pace="--lockstep-can vcan0"; fi
box_summary() {  # frame sets processed and the states seen, from hullcapd's log
  sets=$(sed -n 's/.*stopped after \([0-9]*\) frame sets.*/\1/p' $out/box.hullcapd.log | tail -1)
  states=$(sed -n 's/.*state \([a-z-]*\) -> \([a-z-]*\).*/\2/p' $out/box.hullcapd.log | tr '\n' ',' | sed 's/,$//')
  echo "sets=${sets:-?} states=${states:-none}"
}
box_ready() {
  if ! has hullcapd; then echo "hullcapd not built"; return 1; fi
  if ! has hullcap-board; then echo "hullcap-board (vivid-feed) not built"; return 1; fi
  if [ ! -f /share/in/frames/frames.txt ]; then echo "no rendered frames in /share/in/frames"; return 1; fi
  return 0
}
if wants loop || wants faults; then
  if ! why=$(box_ready); then
    wants loop && mark hullcapd-e2e SKIP "$why"
    wants faults && mark hullcapd-faults SKIP "$why"
  elif ! loop_setup; then
    mark hullcapd-e2e FAIL "vivid loop set-up failed"
  else
    rm -f /tmp/feed-ready /tmp/go
    hullcap-board vivid-feed --from /share/in/frames --out $outs --capture $caps --seconds 900 \
      --hold-empty /tmp/go --loop-motion $pace --log $out/box.feed.log --ready-file /tmp/feed-ready \
      > $out/box.feed.stderr 2>&1 &
    feed=$!
    for n in $(seq 100); do [ -e /tmp/feed-ready ] && break; sleep 0.1; done
    candump -D -L vcan0 > $out/box.candump.log 2>/dev/null &
    dump=$!
    echo "box: hullcapd start at $(now)" > $out/box.events
    # vivid's five instances run free (not in phase like the box's cameras),
    # and under software emulation hullcapd's capture thread dequeues late:
    # a whole frame period of grouping tolerance and 200 ms of waiting for a
    # set's last camera keep the frame sets complete (the host's eval always
    # carves from all five cameras).
    echo "camera.sync_tolerance_ms = ${hullcap_sync_tolerance_ms:-40}" > /tmp/box.conf
    echo "pipeline.group_max_wait_ms = ${hullcap_group_wait_ms:-200}" >> /tmp/box.conf
    hullcapd --config /tmp/box.conf --cameras $cam_specs --calibration /share/in/paper-5cam.rig --can-iface vcan0 --learn-frames 25 \
      --log-level info --can-log $out/box.hullcapd-can.log --seconds 900 > $out/box.hullcapd.log 2>&1 &
    box=$!
    # Release the walk once the background is learned (or after 90 s).
    for n in $(seq 900); do
      grep -q "learn-background -> " $out/box.hullcapd.log 2>/dev/null && break
      [ -d /proc/$box ] || break
      sleep 0.1
    done
    touch /tmp/go
    echo "box: motion released at $(now)" >> $out/box.events
    sleep $motion_s
    echo "fault: start at $(now)" >> $out/box.events
    if wants faults; then
      (
        # Marker frames (id 0x7F0, not in the DBC) bracket the outage on the
        # wire itself, in candump's clock: 00 just before the interface goes
        # down, 01 half a second after it is up again. Only frames hullcapd
        # logged between them may be missing from the recording.
        cansend vcan0 7F0#00
        echo "fault: vcan0 down at $(now)"; /sbin/ip link set vcan0 down
        sleep 3; echo "fault: vcan0 up at $(now)"; /sbin/ip link set vcan0 up
        sleep 0.5; cansend vcan0 7F0#01
        sleep 5; echo "fault: video1 stream stopped at $(now)"; v4l2-ctl -d /dev/video1 -c percentage_of_dropped_buffers=100
        sleep 5; echo "fault: video1 stream resumed at $(now)"; v4l2-ctl -d /dev/video1 -c percentage_of_dropped_buffers=0
        sleep 5; echo "fault: video2 disconnected at $(now)"; v4l2-ctl -d /dev/video2 -c disconnect=1 2>&1
        sleep 10; echo "fault: end at $(now)"
      ) >> $out/box.events 2>&1
    fi
    alive=no; [ -d /proc/$box ] && alive=yes
    feed_alive=no; [ -d /proc/$feed ] && feed_alive=yes
    kill -TERM $box 2>/dev/null
    wait $box; box_status=$?
    sleep 1
    kill $dump; wait $dump 2>/dev/null
    kill $feed; wait $feed 2>/dev/null
    echo "box: hullcapd exit $box_status (alive before SIGTERM: $alive) at $(now)" >> $out/box.events
    if [ $feed_alive = no ]; then
      verdict=FAIL; detail="the vivid feed was not running at the end: $(tail -1 $out/box.feed.stderr)"
    elif [ $alive = yes ] && [ $box_status = 0 ]; then
      verdict=PASS; detail="ran until SIGTERM, exit 0"
    else
      verdict=FAIL; detail="alive before SIGTERM: $alive, exit $box_status: $(tail -1 $out/box.hullcapd.log)"
    fi
    wants loop && mark hullcapd-e2e $verdict "$detail, $(box_summary) (angles checked on the host)"
    wants faults && mark hullcapd-faults $verdict "$detail through the faults (states on CAN checked on the host)"
    rmmod vivid
  fi
fi

dmesg > $out/dmesg.txt
echo "HULLCAP-TIME tests=$(awk "BEGIN{print $(now)-$t0}")s"
if [ $failed = 0 ]; then verdict=PASS; else verdict=FAIL; fi
echo "HULLCAP-RESULT $verdict passed=$passed failed=$failed skipped=$skipped"
