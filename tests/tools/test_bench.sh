#!/bin/bash
# hullcap bench: a quick run of the silhouette and carving stages writes the
# keys the issue names (silhouettes_ms, carve_ms keyed by voxel mm,
# allocations_per_frame == 0) and the carve-time plot; bad input exits 2.
# (Times are not asserted: benchmarks report, tests do not time.)
set -u
BIN="${HULLCAP_BIN_DIR:?}/hullcap"
TMP="${HULLCAP_TEST_TMP:?}/bench.$$"
mkdir -p "$TMP"
trap 'rm -rf "$TMP"' EXIT
fail() { echo "FAIL: $*"; exit 1; }

"$BIN" bench --quick --frames 3 --stage silhouettes,carve --json "$TMP/b.json" --plot "$TMP/carve.png" > "$TMP/log" 2>&1 || { cat "$TMP/log"; fail "quick bench failed"; }
/usr/bin/python3 - "$TMP/b.json" <<'PY' || fail "JSON keys"
import json, sys
j = json.load(open(sys.argv[1]))
assert j["silhouettes_ms"] > 0
assert set(j["carve_ms"].keys()) >= {"40", "60"}, j["carve_ms"]
assert all(v > 0 for v in j["carve_ms"].values())
assert j["allocation_hooks"] is True
assert j["allocations_per_frame"] == 0, j["allocations_per_frame"]
PY
[ -s "$TMP/carve.png" ] || fail "no plot written"
# The stall-overlap probe: the time every CPU stalled together cannot exceed
# any one CPU's stalled time, nor the shared long gaps their count.
"$BIN" bench --quick --stage vcpu-overlap --json "$TMP/o.json" > "$TMP/log" 2>&1 || { cat "$TMP/log"; fail "vcpu-overlap failed"; }
/usr/bin/python3 - "$TMP/o.json" <<'PY' || fail "vcpu-overlap JSON"
import json, os, sys
o = json.load(open(sys.argv[1]))["vcpu_overlap"]
assert len(o["cpus"]) == os.cpu_count(), o["cpus"]
assert 0 <= o["all_stalled_ms"] <= min(c["stalled_ms"] for c in o["cpus"]) + 1e-6, o
assert 0 <= o["gaps_over_5ms_shared_by_all"] <= o["gaps_over_5ms"], o
PY
"$BIN" bench --stage no_such_stage > /dev/null 2>&1
[ $? -eq 2 ] || fail "unknown stage: exit status not 2"
"$BIN" bench --frames 0 > /dev/null 2>&1
[ $? -eq 2 ] || fail "--frames 0: exit status not 2"
echo "bench: ok"
