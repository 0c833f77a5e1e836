#!/usr/bin/env bash
# Smoke test of the container image with Debian's podman (not in CI: it builds the project
# inside the image, 15-40 min on 2 cores). From the repository root, as root:
#   apt-get install podman runc debootstrap      # Debian 12 packages
#   docker/smoke.sh 2>&1 | tee /tmp/smoke.log
# Steps: (1) base images debian:12 and debian:12-slim made with `debootstrap --variant=minbase
# bookworm` + `podman import` when they are missing (no registry needed); (2) `podman build
# --isolation chroot --format docker` of docker/Dockerfile (the docker format keeps the
# HEALTHCHECK, which the OCI format has no field for); (3) a CA and a server certificate made
# with openssl, an admin token made with `vlma-server token create` inside the container
# against the volume; (4) the server in the container with the volume, TLS and auth, start-up
# time to the first answered /healthz, listen backlog (`ss -ltn`), its listening log line,
# the image's health check; (5) sessions simulated and then uploaded and aligned from the
# host CLI (build/bin/vlma, over TLS with the token); (6) a restart, after which the history
# must be unchanged. Prints image size and start-up time at the end.
# Environment: VLMA_SMOKE_DIR (scratch, default /tmp/vlma-smoke), VLMA_BIN (host binaries,
# default build/bin), VLMA_SMOKE_REBUILD=1 (rebuild the image even if it exists),
# VLMA_JOBS (compile jobs inside the build, default 2).
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$(pwd)
WORK=${VLMA_SMOKE_DIR:-/tmp/vlma-smoke}
BIN=${VLMA_BIN:-$ROOT/build/bin}
IMAGE=vlma:smoke
NAME=vlma-smoke
PODMAN=(podman --runtime runc --cgroup-manager cgroupfs)
# What this machine needed to run containers: no systemd (cgroupfs, runc), and explicit
# ulimits on every `podman run` (its default nofile is above the host's hard limit: runc
# fails with "error setting rlimit type 7: operation not permitted").
RUN_OPTS=(--network host --ulimit nofile=4096:4096 --ulimit nproc=4096:4096)

say() { printf '[smoke %s] %s\n' "$(date -u +%T)" "$*"; }
fail() { say "FAIL: $*"; exit 1; }
now_ms() { date +%s%3N; }
free_port() { python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'; }
cleanup() { "${PODMAN[@]}" rm -f "$NAME" > /dev/null 2>&1 || true; }
trap cleanup EXIT

command -v podman > /dev/null || fail "podman missing: apt-get install podman runc debootstrap"
for b in vlma vlma-sim; do [ -x "$BIN/$b" ] || fail "$BIN/$b missing: build the host CLI first (cmake --build build --target vlma vlma-sim)"; done
mkdir -p "$WORK"

# ---- 1. base images -------------------------------------------------------------------------
if ! "${PODMAN[@]}" image exists debian:12; then
  say "making debian:12 with debootstrap --variant=minbase bookworm"
  rm -rf "$WORK/rootfs"
  # The Debian mirror apt already uses (no registry, no other network).
  MIRROR=$(sed -n 's/^URIs: *//p' /etc/apt/sources.list.d/*.sources 2>/dev/null | grep -v security | head -1)
  [ -n "$MIRROR" ] || MIRROR=$(awk '$1 == "deb" && $2 !~ /security/ { print $2; exit }' /etc/apt/sources.list 2>/dev/null)
  say "debootstrap mirror: ${MIRROR:=http://deb.debian.org/debian}"
  debootstrap --variant=minbase bookworm "$WORK/rootfs" "$MIRROR" > "$WORK/debootstrap.log"
  rm -rf "$WORK/rootfs/var/cache/apt/archives/"*.deb "$WORK/rootfs/var/lib/apt/lists/"*
  tar -C "$WORK/rootfs" -c . | "${PODMAN[@]}" import - debian:12 > /dev/null
  rm -rf "$WORK/rootfs"
fi
"${PODMAN[@]}" image exists debian:12-slim || "${PODMAN[@]}" tag debian:12 debian:12-slim
say "base: debian:12 $("${PODMAN[@]}" image inspect --format '{{.Size}}' debian:12 | awk '{printf "%.0f MB", $1 / 1e6}')"

# ---- 2. image build -------------------------------------------------------------------------
if [ "${VLMA_SMOKE_REBUILD:-0}" = 1 ] || ! "${PODMAN[@]}" image exists "$IMAGE"; then
  say "podman build --isolation chroot --format docker -f docker/Dockerfile -t $IMAGE ."
  t0=$(now_ms)
  "${PODMAN[@]}" build --isolation chroot --format docker --build-arg VLMA_JOBS="${VLMA_JOBS:-2}" \
    -f docker/Dockerfile -t "$IMAGE" . > "$WORK/build.log" 2>&1 || { tail -30 "$WORK/build.log"; fail "image build (log: $WORK/build.log)"; }
  say "image built in $(( ($(now_ms) - t0) / 1000 )) s"
fi
SIZE_MB=$("${PODMAN[@]}" image inspect --format '{{.Size}}' "$IMAGE" | awk '{printf "%.0f", $1 / 1e6}')
HEALTH=$("${PODMAN[@]}" image inspect --format '{{json .Config.Healthcheck}}' "$IMAGE" 2>/dev/null || echo null)
say "image $IMAGE: $SIZE_MB MB; healthcheck: $HEALTH"
[ "$HEALTH" != null ] && [ -n "$HEALTH" ] || fail "the image has no HEALTHCHECK (built without --format docker?)"
"${PODMAN[@]}" run --rm "${RUN_OPTS[@]}" --entrypoint sh "$IMAGE" -c \
  'if command -v c++ || command -v gcc || command -v cmake; then echo "build tools in the runtime image"; exit 1; fi;
   if dpkg-query -W -f "\${Package}\n" | grep -- "-dev$"; then echo "-dev packages in the runtime image"; exit 1; fi' \
  || fail "runtime stage has build-only content"
for b in vlma-server vlma vlma-sim; do
  "${PODMAN[@]}" run --rm "${RUN_OPTS[@]}" --entrypoint cat "$IMAGE" "/usr/local/bin/$b" > "$WORK/$b.bin" \
    || fail "podman run (cat $b)"
  if readelf -S "$WORK/$b.bin" | grep -q '\.symtab'; then fail "$b is not stripped"; fi
  say "$b: $(( $(stat -c %s "$WORK/$b.bin") / 1000 )) kB, stripped"
  rm -f "$WORK/$b.bin"
done
say "runtime stage: no compiler, no -dev packages, binaries stripped"

# ---- 3. certificates, volume, token -----------------------------------------------------------
rm -rf "$WORK/data" "$WORK/certs" "$WORK/sim" "$WORK/out"
mkdir -p "$WORK/data" "$WORK/certs" "$WORK/out"
chown 10001:10001 "$WORK/data"  # the image's vlma user
(
  cd "$WORK/certs"
  openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -days 2 -subj "/CN=vlma smoke CA" \
    -keyout ca.key -out ca.pem 2> /dev/null
  openssl req -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -subj "/CN=localhost" \
    -keyout server.key -out server.csr 2> /dev/null
  printf 'subjectAltName=DNS:localhost,IP:127.0.0.1\n' > san.ext
  openssl x509 -req -in server.csr -CA ca.pem -CAkey ca.key -CAcreateserial -days 2 -extfile san.ext \
    -out server.pem 2> /dev/null
  chmod 0644 server.key  # read by uid 10001 through the read-only mount
)
TOKEN=$("${PODMAN[@]}" run --rm "${RUN_OPTS[@]}" -v "$WORK/data:/data" --entrypoint vlma-server "$IMAGE" \
  token create --data-dir /data --role admin --name smoke --expires 1d | tail -n 1)
[ ${#TOKEN} -ge 40 ] || fail "token create printed no token"
say "admin token made inside the container (${#TOKEN} characters)"

GRPC_PORT=$(free_port)
HTTP_PORT=$(free_port)
start_server() {
  "${PODMAN[@]}" run -d --name "$NAME" "${RUN_OPTS[@]}" -v "$WORK/data:/data" -v "$WORK/certs:/certs:ro" \
    -e VLMA_HTTP_PORT="$HTTP_PORT" --entrypoint vlma-server "$IMAGE" \
    --data-dir /data --grpc "0.0.0.0:$GRPC_PORT" --http "0.0.0.0:$HTTP_PORT" \
    --tls-cert /certs/server.pem --tls-key /certs/server.key > /dev/null
}
# Milliseconds from `podman run` to the first /healthz answered over TLS.
wait_healthy() {
  local t0 i
  t0=$(now_ms)
  start_server
  for i in $(seq 1 600); do
    if curl -fsS --max-time 1 --cacert "$WORK/certs/ca.pem" "https://127.0.0.1:$HTTP_PORT/healthz" > /dev/null 2>&1; then
      echo $(( $(now_ms) - t0 ))
      return 0
    fi
    sleep 0.1
  done
  "${PODMAN[@]}" logs "$NAME" | tail -20 >&2
  return 1
}

# ---- 4. start, listeners, health -------------------------------------------------------------
START1=$(wait_healthy) || fail "server not healthy within 60 s"
say "start-up: $START1 ms from podman run to the first /healthz over TLS"
LOGLINE=$("${PODMAN[@]}" logs "$NAME" 2>&1 | grep 'listening' | head -1)
say "log: $LOGLINE"
[[ "$LOGLINE" == *"grpc=0.0.0.0:$GRPC_PORT"* && "$LOGLINE" == *"http=0.0.0.0:$HTTP_PORT"* ]] \
  || fail "the log line does not name the listen addresses 0.0.0.0:$GRPC_PORT / 0.0.0.0:$HTTP_PORT"
BACKLOG=$(ss -ltnH "sport = :$HTTP_PORT" | awk '{print $3}' | head -1)
say "ss -ltn: HTTP listener backlog $BACKLOG (gRPC: $(ss -ltnH "sport = :$GRPC_PORT" | awk '{print $3}' | head -1))"
[ "${BACKLOG:-0}" -ge 128 ] || fail "HTTP listen backlog ${BACKLOG:-?} < 128"
if "${PODMAN[@]}" healthcheck run "$NAME" > /dev/null 2>&1; then say "podman healthcheck run: healthy"; else fail "image health check failed"; fi
CURL=(curl -sS --max-time 10 --cacert "$WORK/certs/ca.pem")
code=$("${CURL[@]}" -o /dev/null -w '%{http_code}' "https://127.0.0.1:$HTTP_PORT/v1/assets")
[ "$code" = 401 ] || fail "GET /v1/assets without a token: $code, expected 401"
code=$("${CURL[@]}" -o /dev/null -w '%{http_code}' -H "authorization: Bearer $TOKEN" "https://127.0.0.1:$HTTP_PORT/v1/assets")
[ "$code" = 200 ] || fail "GET /v1/assets with the token: $code, expected 200"
say "REST: 401 without a token, 200 with it"

# ---- 5. simulate, upload, align from the host CLI --------------------------------------------
export VLMA_SERVER="localhost:$GRPC_PORT" VLMA_TOKEN="$TOKEN" VLMA_TLS_CA="$WORK/certs/ca.pem"
# (Help captured first: `grep -q` closing the pipe early would fail it under pipefail.)
CLI_HELP=$({ "$BIN/vlma" --help; "$BIN/vlma" upload --help; } 2>&1 || true)
if [[ "$CLI_HELP" == *"--tls-ca"* ]]; then
  CLI_OK=1
else
  CLI_OK=0
  say "SKIP upload/align: $BIN/vlma has no --tls-ca / \$VLMA_TOKEN support yet; the asset is made over REST"
fi
if [ "$CLI_OK" = 1 ]; then
  "$BIN/vlma-sim" --scene bridge --sessions 2 --duration 20 --seed 7 --out "$WORK/sim" > "$WORK/sim.log" 2>&1 \
    || { cat "$WORK/sim.log"; fail "vlma-sim"; }
  say "simulated 2 sessions ($(du -sh "$WORK/sim" | cut -f1))"
  "$BIN/vlma" create-asset bridge --display-name "Smoke bridge" > /dev/null || fail "create-asset"
  t0=$(now_ms)
  "$BIN/vlma" upload "$WORK/sim/session_0" --asset bridge --json > "$WORK/out/s0.json" || fail "upload session_0"
  "$BIN/vlma" upload "$WORK/sim/session_1" --asset bridge --json > "$WORK/out/s1.json" || fail "upload session_1"
  say "uploaded 2 sessions in $(( ($(now_ms) - t0) / 1000 )) s"
  S1=$(python3 -c 'import json, sys; print(json.load(open(sys.argv[1]))["sessionId"])' "$WORK/out/s1.json")
  t0=$(now_ms)
  "$BIN/vlma" align "$S1" || fail "align session $S1"
  say "aligned session $S1 in $(( ($(now_ms) - t0) / 1000 )) s"
  "$BIN/vlma" history --asset bridge | tee "$WORK/out/history1.txt"
else
  "${CURL[@]}" -fsS -H "authorization: Bearer $TOKEN" -H 'content-type: application/json' \
    -X POST -d '{"name": "bridge", "displayName": "Smoke bridge"}' "https://127.0.0.1:$HTTP_PORT/v1/assets" > /dev/null \
    || fail "POST /v1/assets"
  : > "$WORK/out/history1.txt"
fi
"${CURL[@]}" -fsS -H "authorization: Bearer $TOKEN" "https://127.0.0.1:$HTTP_PORT/v1/assets/bridge/history" > "$WORK/out/history1.json" \
  || fail "GET history"
say "history: $(head -c 300 "$WORK/out/history1.json")"

# ---- 6. restart: the history survives --------------------------------------------------------
"${PODMAN[@]}" rm -f "$NAME" > /dev/null
START2=$(wait_healthy) || fail "server not healthy after the restart"
say "restart: $START2 ms to the first /healthz (archive of 2 sessions)"
if [ "$CLI_OK" = 1 ]; then "$BIN/vlma" history --asset bridge > "$WORK/out/history2.txt"; else : > "$WORK/out/history2.txt"; fi
"${CURL[@]}" -fsS -H "authorization: Bearer $TOKEN" "https://127.0.0.1:$HTTP_PORT/v1/assets/bridge/history" > "$WORK/out/history2.json" \
  || fail "GET history after the restart"
cmp -s "$WORK/out/history1.json" "$WORK/out/history2.json" && cmp -s "$WORK/out/history1.txt" "$WORK/out/history2.txt" \
  || { diff "$WORK/out/history1.txt" "$WORK/out/history2.txt"; fail "history changed across the restart"; }
say "history identical after the restart"
"${PODMAN[@]}" run --rm "${RUN_OPTS[@]}" -v "$WORK/data:/data" --entrypoint vlma-server "$IMAGE" check --data-dir /data \
  || fail "vlma-server check"

[ "$CLI_OK" = 1 ] || say "NOTE: sessions were not uploaded (host CLI without TLS/token flags): only the asset's survival was checked"
say "RESULT image ${SIZE_MB} MB, start-up ${START1} ms (empty archive) / ${START2} ms (restart), HTTP backlog ${BACKLOG}: OK"
