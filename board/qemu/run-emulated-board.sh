#!/usr/bin/env bash
# run-emulated-board.sh: boot the emulated board (Debian's kernel + a busybox
# initramfs with vcan and vivid) under qemu and run the guest tests.
#
#   board/qemu/run-emulated-board.sh --work DIR [--bin-dir DIR] [--tests "v4l2 can loop faults"]
#        [--seconds N] [--timeout S] [--memory MB] [--cpus N] [--share-in DIR]
#
# --work      scratch folder: initramfs, console log, share/ (9p exchange
#             folder; the guest writes share/out/, reads share/in/)
# --bin-dir   the build's bin/ folder: its hullcapd and hullcap go in
# Exit: 0 every guest test passed, 1 a test failed or the VM did not finish,
#       77 the board cannot run here (no qemu, no kernel package): "SKIPPED:"
#       line with the reason.
# Only "HULLCAP-" marker lines of the console are parsed; the whole console
# is kept in WORK/console.log.
set -uo pipefail
here=$(cd "$(dirname "$0")" && pwd)
work="" bin_dir="" tests="v4l2 can loop faults" seconds=4 timeout_s=240 memory=1536 cpus=2 share_in=""
while [[ $# -gt 0 ]]; do
  case $1 in
    --work) work=$2; shift 2;;
    --bin-dir) bin_dir=$2; shift 2;;
    --tests) tests=$2; shift 2;;
    --seconds) seconds=$2; shift 2;;
    --timeout) timeout_s=$2; shift 2;;
    --memory) memory=$2; shift 2;;
    --cpus) cpus=$2; shift 2;;
    --share-in) share_in=$2; shift 2;;
    *) echo "run-emulated-board: unknown option $1" >&2; exit 2;;
  esac
done
[[ -n "$work" ]] || { echo "run-emulated-board: --work DIR is required" >&2; exit 2; }
skip() { echo "SKIPPED: $*"; exit 77; }

command -v qemu-system-x86_64 >/dev/null || skip "qemu-system-x86_64 not installed (Debian package qemu-system-x86)"
command -v busybox >/dev/null || [[ -x /bin/busybox ]] || skip "busybox not installed (Debian package busybox-static)"
for tool in candump cansend; do command -v $tool >/dev/null || skip "$tool not installed (Debian package can-utils)"; done
command -v v4l2-ctl >/dev/null || skip "v4l2-ctl not installed (Debian package v4l-utils)"
[[ -x /sbin/ip ]] || skip "/sbin/ip not installed (Debian package iproute2)"

t_start=$(date +%s.%N)
kernel_dir=$("$here/fetch-kernel.sh" | tail -1) || skip "Debian's kernel package could not be fetched (apt-get download failed: no network or no apt lists)"
t_fetched=$(date +%s.%N)

mkdir -p "$work"
rm -rf "$work/share/out"
mkdir -p "$work/share/out" "$work/share/in"
if [[ -n "$share_in" ]]; then cp -r "$share_in"/. "$work/share/in/"; fi

programs=(/sbin/ip /usr/bin/candump /usr/bin/cansend /usr/bin/cangen /usr/bin/v4l2-ctl)
# hullcap-board, not the full hullcap: that one links OpenCV (~270 MB more).
for p in hullcapd hullcap-board; do
  [[ -n "$bin_dir" && -x "$bin_dir/$p" ]] && programs+=("$bin_dir/$p")
done
"$here/build-initramfs.sh" "$kernel_dir" "$work/initramfs.cpio" "${programs[@]}" || {
  echo "run-emulated-board: building the initramfs failed"; exit 1; }
t_built=$(date +%s.%N)

kver=$(cat "$kernel_dir/kernel-release")
# KVM when /dev/kvm works, else software emulation (TCG). A /dev/kvm without
# the CPU's vmx/svm flag was seen to hang the guest right after the kernel's
# decompressor (a microVM host): trust it only with the flag.
# HULLCAP_BOARD_ACCEL=kvm|tcg overrides.
accel_name=${HULLCAP_BOARD_ACCEL:-}
if [[ -z "$accel_name" ]]; then
  accel_name=tcg
  if [[ -r /dev/kvm && -w /dev/kvm ]] && grep -qwE 'vmx|svm' /proc/cpuinfo; then accel_name=kvm; fi
fi
# Under TCG the guest CPU has no AVX2: qemu emulates AVX2 instructions one
# helper call at a time, which made the fit's AVX2 kernels 6x slower than its
# scalar ones (qemu-x86_64 -cpu max: 1852 vs 317 ms per warm obe frame), and
# a first person search took 260 s. Without AVX2 the project's run-time
# dispatch picks the scalar fit and SSE2 silhouette kernels.
if [[ $accel_name == kvm ]]; then accel=(-accel kvm -cpu host); else accel=(-accel tcg,thread=multi -cpu max,avx2=off); fi
# HULLCAP_BOARD_APPEND: more guest settings (hullcap_repeat=N
# hullcap_motion_seconds=S ..., see guest/tests.sh).
cmdline="console=ttyS0 panic=-1 quiet loglevel=4 hullcap_tests=${tests// /,} hullcap_seconds=$seconds hullcap_accel=$accel_name ${HULLCAP_BOARD_APPEND:-}"
echo "run-emulated-board: kernel $kver, accel $accel_name, ${cpus} vCPU, ${memory} MB, tests: $tests"
timeout --kill-after=10 "$timeout_s" qemu-system-x86_64 "${accel[@]}" -smp "$cpus" -m "$memory" \
  -kernel "$kernel_dir/root/boot/vmlinuz-$kver" -initrd "$work/initramfs.cpio" \
  -append "$cmdline" \
  -display none -monitor none -serial stdio -nodefaults -no-reboot \
  -fsdev local,id=share,path="$work/share",security_model=none \
  -device virtio-9p-pci,fsdev=share,mount_tag=hullcap \
  </dev/null > "$work/console.log" 2>&1
qemu_status=$?
t_done=$(date +%s.%N)

grep -a '^HULLCAP-' "$work/console.log" | tr -d '\r'
fmt() { awk "BEGIN{printf \"%.1f\", $1}"; }
echo "run-emulated-board: timings: fetch $(fmt "$t_fetched-$t_start") s, initramfs $(fmt "$t_built-$t_fetched") s ($(du -m "$work/initramfs.cpio" | cut -f1) MB), qemu $(fmt "$t_done-$t_built") s, total $(fmt "$t_done-$t_start") s"
if [[ $qemu_status -eq 124 || $qemu_status -eq 137 ]]; then
  echo "run-emulated-board: FAIL: the VM did not power off within ${timeout_s} s (console: $work/console.log)"
  tail -20 "$work/console.log"
  exit 1
fi
result=$(grep -a '^HULLCAP-RESULT ' "$work/console.log" | tail -1 | tr -d '\r')
if [[ -z "$result" ]]; then
  echo "run-emulated-board: FAIL: no HULLCAP-RESULT line (qemu exit $qemu_status; console: $work/console.log)"
  tail -30 "$work/console.log"
  exit 1
fi
[[ "$result" == "HULLCAP-RESULT PASS "* ]] && exit 0
exit 1
