#!/bin/bash
# hullcap eval: bad input gets a one-line error and exit status 2; a tiny
# real run (3 frames, ground-truth masks, 45 mm, obe) writes JSON with the
# documented keys and a PNG plot.
set -u
bin="${HULLCAP_BIN_DIR:?}/hullcap"
tmp="${HULLCAP_TEST_TMP:-/tmp}/eval_cli.$$"
mkdir -p "$tmp"
fail() { echo "FAIL: $*"; exit 1; }

out=$("$bin" eval --sequence linear_walk --mode bogus 2>&1); rc=$?
[ $rc -eq 2 ] || fail "bad --mode: exit $rc"
echo "$out" | grep -q "mode" || fail "bad --mode: message '$out'"

out=$("$bin" eval 2>&1); rc=$?
[ $rc -eq 2 ] || fail "no sequence: exit $rc"

out=$("$bin" eval --sequence no_such_sequence --input masks 2>&1); rc=$?
[ $rc -eq 2 ] || fail "unknown sequence: exit $rc ($out)"

out=$("$bin" eval --motion /nonexistent.bvh 2>&1); rc=$?
[ $rc -eq 2 ] || fail "missing BVH: exit $rc ($out)"

"$bin" eval --motion "${HULLCAP_SHARED_DIR:?}/data/mocap/cmu_02_01_walk.bvh" --start 0.3 --frames 3 \
  --voxel-mm 45 --mode obe --input masks --json "$tmp/r.json" --csv "$tmp/r.csv" --plot "$tmp/r.png" > "$tmp/out.txt" 2>&1 \
  || fail "tiny run failed: $(cat "$tmp/out.txt")"
for key in frames mean_mm max_mm min_mm std_mm angle_mean_deg ms_per_frame; do
  grep -q "\"$key\"" "$tmp/r.json" || fail "JSON lacks $key"
done
grep -q '"frames": 3' "$tmp/r.json" || fail "JSON frames != 3"
python3 -c "import json,sys; d=json.load(open(sys.argv[1])); p=d['angle_per_dof_deg']; assert len(p)==29 and 'bias' in p['neck_rotation'], p" "$tmp/r.json" \
  || fail "JSON angle_per_dof_deg: 29 DOFs with mean_abs / bias"
[ "$(wc -l < "$tmp/r.csv")" -eq 4 ] || fail "CSV rows"
head -c 8 "$tmp/r.png" | od -c | grep -q "P   N   G" || fail "plot is not a PNG"
rm -rf "$tmp"
echo ok
