#!/bin/bash
# hullcap eval-silhouettes: a short run writes the JSON keys the issue names,
# with values in range; bad input exits 2 with a one-line error.
set -u
BIN="${HULLCAP_BIN_DIR:?}/hullcap"
TMP="${HULLCAP_TEST_TMP:?}/eval_silhouettes.$$"
mkdir -p "$TMP"
trap 'rm -rf "$TMP"' EXIT
fail() { echo "FAIL: $*"; exit 1; }

"$BIN" eval-silhouettes --sequence linear_walk --frames 2 --learn 12 --json "$TMP/out.json" > "$TMP/log" 2>&1 || { cat "$TMP/log"; fail "short run failed"; }
/usr/bin/python3 - "$TMP/out.json" <<'PY' || fail "JSON keys"
import json, sys
j = json.load(open(sys.argv[1]))
for k in ("f1", "mog2_f1", "shadow_background_fraction", "precision", "recall", "per_camera"):
    assert k in j, k
assert 0.5 < j["f1"] <= 1.0, j["f1"]
assert 0.0 <= j["mog2_f1"] <= 1.0
assert 0.5 <= j["shadow_background_fraction"] <= 1.0
assert len(j["per_camera"]) == 5
PY
grep -q "MOG2" "$TMP/log" || fail "table lacks the MOG2 columns"

"$BIN" eval-silhouettes --sequence no_such_sequence > "$TMP/err" 2>&1
[ $? -eq 2 ] || fail "unknown sequence: exit status not 2"
[ "$(wc -l < "$TMP/err")" -ge 1 ] || fail "no error message"
"$BIN" eval-silhouettes > /dev/null 2>&1
[ $? -eq 2 ] || fail "missing --sequence: exit status not 2"
"$BIN" eval-silhouettes --sequence linear_walk --alpha-tol -1 > /dev/null 2>&1
[ $? -eq 2 ] || fail "bad --alpha-tol: exit status not 2"
"$BIN" eval-silhouettes --sequence linear_walk --shadow-rule sometimes > /dev/null 2>&1
[ $? -eq 2 ] || fail "bad --shadow-rule: exit status not 2"
echo "eval-silhouettes: ok"
