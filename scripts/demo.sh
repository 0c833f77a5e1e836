#!/usr/bin/env bash
# The main job on an embedded default: set up, start vlma-server on loopback with a fresh
# archive, simulate three inspection visits of a bridge as a chain (visit 3 overlaps only
# visit 2), upload them, align each against the whole archive, print the asset history and
# the ATE of every visit against ground truth, and draw the visits in the asset frame.
# Output goes to ${VLMA_DEMO_DIR:-build/demo}.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
BUILD_DIR=${VLMA_BUILD_DIR:-build}
BIN="$BUILD_DIR/bin"
OUT=${VLMA_DEMO_DIR:-$BUILD_DIR/demo}
DURATION=${VLMA_DEMO_DURATION:-30}
rm -rf "$OUT"
mkdir -p "$OUT"

echo
echo "== simulating 3 visits of the bridge scene (${DURATION} s each; visit k overlaps only k-1 and k+1)"
"$BIN/vlma-sim" --scene bridge --seed 42 --sessions 3 --duration "$DURATION" --chain --drift 1 \
  --changes some --out "$OUT/sim"

echo
echo "== starting vlma-server (archive in $OUT/data, loopback, ephemeral ports)"
"$BIN/vlma-server" --data-dir "$OUT/data" --grpc 127.0.0.1:0 --http 127.0.0.1:0 > "$OUT/server.log" 2>&1 &
SERVER_PID=$!
trap 'kill $SERVER_PID 2>/dev/null || true; wait $SERVER_PID 2>/dev/null || true' EXIT
for _ in $(seq 100); do
  grep -q "listening" "$OUT/server.log" 2>/dev/null && break
  sleep 0.1
done
LINE=$(grep -m1 "listening" "$OUT/server.log") || { cat "$OUT/server.log"; exit 1; }
GRPC=$(sed -E 's/.*grpc=([^ ]+).*/\1/' <<< "$LINE")
HTTP=$(sed -E 's/.*http=([^ ]+).*/\1/' <<< "$LINE")
echo "$LINE"
export VLMA_SERVER=$GRPC
# Every call needs an API token (README "Security"): an uploader token for the demo, made
# on the data directory and passed to vlma through $VLMA_TOKEN.
VLMA_TOKEN=$("$BIN/vlma-server" token create --data-dir "$OUT/data" --role uploader --name demo | tail -n 1)
export VLMA_TOKEN
VLMA="$BIN/vlma"

echo
echo "== uploading the visits to asset 'bridge'"
"$VLMA" create-asset bridge --display-name "Creek bridge (simulated)" \
  --description "Three inspection visits of a simulated bridge, each overlapping the previous one"
IDS=()
for k in 0 1 2; do
  json=$("$VLMA" --json upload "$OUT/sim/session_$k" --asset bridge --name "visit-$k")
  id=$(python3 -c 'import json,sys
def find(o):
    if isinstance(o, dict):
        if "sessionId" in o: return o["sessionId"]
        for v in o.values():
            r = find(v)
            if r is not None: return r
print(find(json.load(sys.stdin)))' <<< "$json")
  echo "visit-$k -> session $id"
  IDS+=("$id")
done

echo
echo "== aligning visits 2 and 3 against the whole archive of the asset"
"$VLMA" align "${IDS[1]}"
"$VLMA" align "${IDS[2]}"

echo
echo "== asset history"
"$VLMA" history --asset bridge

echo
echo "== accuracy against ground truth (visit k in the asset frame vs where visit k-1, as placed, puts it)"
for k in 0 1 2; do
  "$VLMA" export trajectory "${IDS[$k]}" --frame asset --out "$OUT/visit-$k.asset.tum" > /dev/null
done
for k in 1 2; do
  prev=$((k - 1))
  mkdir -p "$OUT/eval-$k"
  cp "$OUT/visit-$k.asset.tum" "$OUT/eval-$k/aligned_trajectory.tum"
  echo "visit-$k vs visit-$prev:"
  "$VLMA" evaluate --reference "$OUT/sim/session_$prev" --target "$OUT/sim/session_$k" \
    --reference-trajectory "$OUT/visit-$prev.asset.tum" --alignment "$OUT/eval-$k" --no-maps | sed 's/^/  /'
done

echo
echo "== who saw the start of visit 3? (REST: GET /v1/assets/bridge/observations)"
read -r X Y Z < <(awk '!/^#/ && NF { print $2, $3, $4; exit }' "$OUT/visit-2.asset.tum")
"$VLMA" history --asset bridge --at "$X,$Y,$Z" --radius 5
curl -sf -H "Authorization: Bearer $VLMA_TOKEN" "http://$HTTP/v1/assets/bridge/history" > "$OUT/history.json"
echo "REST history: $OUT/history.json ($(wc -c < "$OUT/history.json") bytes)"

"$VLMA" plot --out "$OUT/asset.png" --title "asset 'bridge': 3 visits in the asset frame" \
  "visit-0 (root)=$OUT/visit-0.asset.tum" "visit-1=$OUT/visit-1.asset.tum" "visit-2=$OUT/visit-2.asset.tum"
echo "archive: $(du -sh "$OUT/data" | cut -f1) in $OUT/data"

echo
echo "== the archive in a browser: http://$HTTP/ (the asset: http://$HTTP/#/assets/bridge)"
printf "%s\n" "$VLMA_TOKEN" > "$OUT/demo.token"
if /usr/bin/python3 scripts/page_screenshot.py "http://$HTTP/#/assets/bridge" "$OUT/asset-page.png" --token-file "$OUT/demo.token"; then
  echo "screenshot of the asset page: $OUT/asset-page.png"
else
  echo "(no screenshot of the asset page: see the message above)"
fi
echo "The server stops with this script; to browse the demo archive again:"
echo "  $BIN/vlma-server token create --data-dir $OUT/data --role reader --name me   # prints a token"
echo "  $BIN/vlma-server --data-dir $OUT/data --http 127.0.0.1:8080   # then open http://127.0.0.1:8080/ and sign in with it"
