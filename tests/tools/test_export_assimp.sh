#!/bin/bash
# `hullcap export` writes BVH that an independent reader (Debian's assimp,
# package assimp-utils) opens: the node count and the animation are checked,
# plus the CSV's header and rows, and bad input (exit 2, nothing written).
set -u
bin="${HULLCAP_BIN_DIR:?}/hullcap"
tmp="${HULLCAP_TEST_TMP:?}/export"
rm -rf "$tmp" && mkdir -p "$tmp"
if ! command -v assimp >/dev/null; then
  echo "SKIPPED: assimp not installed (tools/setup/packages.txt lists assimp-utils)"
  exit 77
fi
fail() { echo "FAIL: $*"; exit 1; }

"$bin" export --sequence linear_walk --bvh "$tmp/walk.bvh" --csv "$tmp/walk.csv" || fail "export failed"
[ -s "$tmp/walk.bvh" ] || fail "no BVH written"

info=$(assimp info "$tmp/walk.bvh" 2>&1) || { echo "$info"; fail "assimp could not load the BVH"; }
echo "$info" | grep -v ' %$'
# 15 segments + 5 end sites (assimp names them ..._End) = 20 nodes (assimp may add a root node).
nodes=$(echo "$info" | sed -n 's/^Nodes: *\([0-9]*\).*/\1/p')
anims=$(echo "$info" | sed -n 's/^Animations: *\([0-9]*\).*/\1/p')
[ -n "$nodes" ] || fail "assimp reported no node count"
[ "$nodes" -ge 20 ] && [ "$nodes" -le 21 ] || fail "assimp sees $nodes nodes, expected 20 (15 joints + 5 end sites)"
[ "${anims:-0}" -eq 1 ] || fail "assimp sees ${anims:-no} animations, expected 1"
channels=$(echo "$info" | sed -n 's/^Animation Channels: *\([0-9]*\).*/\1/p')
[ "${channels:-0}" -eq 15 ] || fail "assimp sees ${channels:-no} animation channels, expected 15 (one per segment)"
for joint in pelvis trunk head upper_arm_l forearm_r hand_l thigh_r shin_l foot_r; do
  echo "$info" | grep -q "$joint" || fail "assimp's node tree lacks $joint"
done

# CSV: header with units, 42 rows of 34 columns.
head -1 "$tmp/walk.csv" | grep -q '^frame,time_s,root_x_mm,root_y_mm,root_z_mm,pelvis_rotation_deg,' || fail "CSV header"
rows=$(($(wc -l < "$tmp/walk.csv") - 1))
[ "$rows" -eq 42 ] || fail "CSV has $rows rows, expected 42"
awk -F, 'NR > 1 && NF != 34 { bad = 1 } END { exit bad }' "$tmp/walk.csv" || fail "a CSV row without 34 columns"

# The picture of the motion is a PNG.
"$bin" export --sequence run --sheet "$tmp/run.png" --sheet-frames 3 >/dev/null || fail "export --sheet"
[ "$(head -c 8 "$tmp/run.png" | od -An -tx1 | tr -d ' \n')" = "89504e470d0a1a0a" ] || fail "--sheet did not write a PNG"

# A plain BVH window (the Daz convention) exports too.
"$bin" export --motion "${HULLCAP_SHARED_DIR:?}/data/mocap/cmu_88_09_stretch_cartwheel.bvh" --start 0.5 --frames 10 \
  --bvh "$tmp/stretch.bvh" || fail "export of a plain BVH"
assimp info "$tmp/stretch.bvh" >/dev/null 2>&1 || fail "assimp could not load the second BVH"

# Bad input: exit 2, one line, nothing written.
printf 'HIERARCHY\nROOT Hips\n{\n OFFSET 0 0\n' > "$tmp/broken.bvh"
err=$("$bin" export --motion "$tmp/broken.bvh" --bvh "$tmp/out.bvh" 2>&1 >/dev/null); rc=$?
[ "$rc" -eq 2 ] || fail "broken BVH: exit $rc, expected 2"
[ "$(echo "$err" | wc -l)" -eq 1 ] || fail "broken BVH: error is not one line: $err"
echo "$err" | grep -q "broken.bvh:line 5" || fail "error does not name the file and line: $err"
[ ! -e "$tmp/out.bvh" ] || fail "a file was written despite the error"
"$bin" export --sequence moonwalk --csv "$tmp/x.csv" 2>/dev/null; rc=$?
[ "$rc" -eq 2 ] || fail "unknown sequence: exit $rc"
"$bin" export --sequence run 2>/dev/null; rc=$?
[ "$rc" -eq 2 ] || fail "no output given: exit $rc"
echo "PASS"
