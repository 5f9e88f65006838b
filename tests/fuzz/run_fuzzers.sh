#!/bin/bash
# Builds the fuzzers with clang++-14 (tests/fuzz/CMakeLists.txt as its own
# project) into OUT and runs each for SECONDS (default 3), starting from the
# committed seeds in tests/fuzz/corpus/<name> plus what earlier runs found
# (OUT/corpus/<name>). A crash, leak or sanitizer report fails the test and
# leaves the reproducer in OUT/artifacts/.
# usage: run_fuzzers.sh OUT [SECONDS]
set -u
out=${1:?usage: run_fuzzers.sh OUT [SECONDS]}
secs=${2:-3}
src=$(cd "$(dirname "$0")" && pwd)
if ! command -v clang++-14 >/dev/null; then
  echo "SKIPPED: clang++-14 not installed (tools/setup/packages.txt lists clang-14, libclang-rt-14-dev)"
  exit 77
fi
if [ ! -e /usr/lib/llvm-14/lib/clang/14.0.6/lib/linux/libclang_rt.fuzzer-x86_64.a ] &&
   ! ls /usr/lib/llvm-14/lib/clang/*/lib/linux/libclang_rt.fuzzer-*.a >/dev/null 2>&1; then
  echo "SKIPPED: libFuzzer runtime missing (libclang-rt-14-dev)"
  exit 77
fi
gen=()
command -v ninja >/dev/null && gen=(-G Ninja)
cmake -S "$src" -B "$out" "${gen[@]}" -DCMAKE_CXX_COMPILER=clang++-14 -DCMAKE_BUILD_TYPE=RelWithDebInfo >"$out.configure.log" 2>&1 ||
  { cat "$out.configure.log"; echo "fuzz: configure failed"; exit 1; }
nice cmake --build "$out" -j2 || { echo "fuzz: build failed"; exit 1; }
mkdir -p "$out/artifacts"
status=0
for name in console_line config_parser candump_line bvh y4m avi_mjpeg; do
  mkdir -p "$out/corpus/$name"
  log="$out/fuzz_$name.log"
  "$out/fuzz_$name" -max_total_time="$secs" -max_len=4096 -rss_limit_mb=2048 -timeout=10 \
      -print_final_stats=1 -artifact_prefix="$out/artifacts/${name}-" \
      "$out/corpus/$name" "$src/corpus/$name" >"$log" 2>&1
  rc=$?
  runs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "$log" | grep -o '[0-9]*$')
  cov=$(grep -o 'cov: [0-9]*' "$log" | tail -1)
  if [ $rc -ne 0 ]; then
    echo "fuzz_$name: FAILED (exit $rc); see $log"
    tail -40 "$log"
    status=1
  else
    echo "fuzz_$name: ${runs:-?} inputs in ${secs}s, ${cov:-cov ?}, no crash"
  fi
done
exit $status
