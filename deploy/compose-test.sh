#!/usr/bin/env bash
# A real docker-compose deployment of gather3d, built and run on this machine, then taken down.
#
#   bash deploy/compose-test.sh [N_ROBOTS]     (as root; run by .ci/run)
#
# Installs a Docker engine and docker-compose from Debian's packages (and debootstrap), starts
# its own dockerd (own data, exec root, socket and pid file; no systemd here) with no iptables
# rules, no IP forwarding and no docker0 bridge, so the engine changes as little of the host as
# it can; builds a local base image with debootstrap when python:3.11-slim is missing (no image
# registry is reachable) and tags it with that name, so deploy/Dockerfile stays the standard
# one; builds the image (pip gets this machine's CA bundle in the build stage only); brings up
# a run of N_ROBOTS (10) identical robot replicas that claim their ids; checks that the driver
# exited 0 and summary.json says gathered, and that the observer's web viewer answered on the
# host's loopback while the run recorded; and tears everything down: the compose project, the
# daemon (stopped by its pid), and whatever the engine changed on the host (iptables rules and
# policies, ip_forward, the docker0 bridge), checked against a snapshot taken before.
#
# If the engine cannot start, it says so in one line and exits 0 (CI goes on); any other
# failure exits 1. Figures (time from `up` to gathered, image size) go to stdout.
set -euo pipefail
cd "$(dirname "$0")/.."
REPO=$PWD
N_ROBOTS=${1:-10}
say() { echo "compose-test: $*"; }
CACHE=${GATHER3D_DOCKER_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/gather3d-docker}
WORK=$(mktemp -d /tmp/gather3d-compose.XXXXXX)
SOCK=$WORK/docker.sock
export DOCKER_HOST=unix://$SOCK
PROJECT=g3ci$$
IMAGE=gather3d:compose-test
DOCKERD_PID=""

if [ "$(id -u)" != 0 ]; then
  say "SKIPPED: needs root (installs packages, starts a Docker daemon)"; exit 0
fi

# -- what the engine may change, before it starts ----------------------------------------------
iptables_state() { iptables-save 2>/dev/null | grep -v -e '^#' -e '^:' | sed 's/\[[0-9:]*\]//' || true; }
iptables_policies() { iptables-save 2>/dev/null | grep '^:' | sed 's/\[[0-9:]*\]//' || true; }
FORWARD_BEFORE=$(cat /proc/sys/net/ipv4/ip_forward)
DOCKER0_BEFORE=$(ip link show docker0 >/dev/null 2>&1 && echo yes || echo no)
links() { ip -o link show | awk -F': ' '{print $2}' | sed 's/@.*//' | sort; }
LINKS_BEFORE=$(links)

install_packages() {
  local missing=()
  command -v dockerd >/dev/null || missing+=(docker.io)
  command -v docker-compose >/dev/null || missing+=(docker-compose)
  command -v debootstrap >/dev/null || missing+=(debootstrap)
  command -v iptables-save >/dev/null || missing+=(iptables)
  if [ ${#missing[@]} -gt 0 ]; then
    say "installing ${missing[*]} (Debian packages)"
    apt-get install -y -qq "${missing[@]}" >"$WORK/apt.log" 2>&1 \
      || { apt-get update -qq >>"$WORK/apt.log" 2>&1 && apt-get install -y -qq "${missing[@]}" >>"$WORK/apt.log" 2>&1; }
  fi
}

restore_host() {
  local status=0
  if [ -n "$DOCKERD_PID" ] && kill -0 "$DOCKERD_PID" 2>/dev/null; then
    if [ -f "$WORK/compose.env" ]; then
      # shellcheck disable=SC2046
      env $(cat "$WORK/compose.env") docker-compose -p "$PROJECT" -f deploy/compose.yaml down -v --remove-orphans \
        >>"$WORK/compose.log" 2>&1 || true
    fi
    kill "$DOCKERD_PID" 2>/dev/null || true
    for _ in $(seq 1 150); do kill -0 "$DOCKERD_PID" 2>/dev/null || break; sleep 0.2; done
    kill -9 "$DOCKERD_PID" 2>/dev/null || true
  fi
  if [ "$(iptables_state)" != "$IPT_BEFORE" ] || [ "$(iptables_policies)" != "$POL_BEFORE" ]; then
    say "restoring iptables from the snapshot"
    for table in filter nat mangle raw; do
      iptables -t "$table" -F 2>/dev/null || true
      iptables -t "$table" -X 2>/dev/null || true
    done
    for chain in INPUT FORWARD OUTPUT; do iptables -P "$chain" ACCEPT 2>/dev/null || true; done
    [ -s "$WORK/iptables.before" ] && iptables-restore <"$WORK/iptables.before"
  fi
  # The daemon leaves mounts under its exec root (netns/default): unmount whatever is under WORK.
  grep -o " $WORK/[^ ]*" /proc/mounts | sort -r | while read -r m; do umount "$m" 2>/dev/null || umount -l "$m" || true; done
  if grep -q -e " $WORK/" -e " $CACHE/" /proc/mounts; then say "ERROR: mounts left under $WORK or $CACHE"; status=1; fi
  echo "$FORWARD_BEFORE" >/proc/sys/net/ipv4/ip_forward
  if [ "$DOCKER0_BEFORE" = no ] && ip link show docker0 >/dev/null 2>&1; then ip link del docker0; fi
  # A compose network's bridge and the containers' veths, had "down" not removed them.
  for link in $(comm -13 <(echo "$LINKS_BEFORE") <(links)); do
    case "$link" in br-*|veth*|docker*) ip link del "$link" 2>/dev/null || true ;; esac
  done
  if [ -n "$(comm -13 <(echo "$LINKS_BEFORE") <(links))" ]; then
    say "ERROR: network links left: $(comm -13 <(echo "$LINKS_BEFORE") <(links) | tr '\n' ' ')"; status=1
  fi
  if [ "$(iptables_state)" != "$IPT_BEFORE" ] || [ "$(iptables_policies)" != "$POL_BEFORE" ] \
    || [ "$(cat /proc/sys/net/ipv4/ip_forward)" != "$FORWARD_BEFORE" ] \
    || { [ "$DOCKER0_BEFORE" = no ] && ip link show docker0 >/dev/null 2>&1; }; then
    say "ERROR: the host is not as it was (iptables, ip_forward or docker0)"; status=1
  elif [ $status = 0 ]; then
    say "host restored: iptables rules and policies, ip_forward=$FORWARD_BEFORE, docker0 $DOCKER0_BEFORE, no links or mounts left"
  fi
  if [ "${GATHER3D_KEEP_WORK:-0}" != 1 ] && [ $status = 0 ]; then rm -rf "$WORK"; fi
  return $status
}

install_packages || { say "SKIPPED: could not install the Docker engine or compose (see apt output)"; exit 0; }
IPT_BEFORE=$(iptables_state)
POL_BEFORE=$(iptables_policies)
iptables-save >"$WORK/iptables.before" 2>/dev/null || true
trap 'rc=$?; restore_host || rc=1; exit $rc' EXIT
trap 'exit 130' INT TERM

# -- the engine ---------------------------------------------------------------------------------
mkdir -p "$CACHE/data"
dockerd --data-root "$CACHE/data" --exec-root "$WORK/exec" --pidfile "$WORK/docker.pid" -H "unix://$SOCK" \
  --iptables=false --ip-forward=false --ip-masq=false --bridge=none >"$WORK/dockerd.log" 2>&1 &
DOCKERD_PID=$!
for _ in $(seq 1 300); do
  docker info >/dev/null 2>&1 && break
  kill -0 "$DOCKERD_PID" 2>/dev/null || break
  sleep 0.2
done
if ! docker info >/dev/null 2>&1; then
  say "SKIPPED: the Docker engine could not start here: $(grep -i -m1 -e error -e fatal "$WORK/dockerd.log" | cut -c1-200)"
  exit 0
fi

# -- the base image, made locally -----------------------------------------------------------------
if ! docker image inspect python:3.11-slim >/dev/null 2>&1; then
  MIRROR=$({ grep -h '^URIs:' /etc/apt/sources.list.d/*.sources 2>/dev/null | awk '{print $2}'
             grep -h '^deb ' /etc/apt/sources.list 2>/dev/null | awk '{print $2}'; } | grep -v security | head -1 || true)
  MIRROR=${MIRROR:-http://deb.debian.org/debian}
  say "building the base image with debootstrap from $MIRROR (once per cache: $CACHE)"
  t0=$(date +%s)
  debootstrap --variant=minbase --include=python3,python3-venv,python3-pip,ca-certificates bookworm \
    "$WORK/rootfs" "$MIRROR" >"$WORK/debootstrap.log" 2>&1
  tar -C "$WORK/rootfs" -c . | docker import - python:3.11-slim >/dev/null
  rm -rf "$WORK/rootfs"
  say "base image in $(( $(date +%s) - t0 )) s"
fi

# -- the image ------------------------------------------------------------------------------------
CTX=$WORK/context
mkdir -p "$CTX"
cp -r pyproject.toml README.md gather3d transport world robot_agent observer orchestrator sim deploy "$CTX"/
find "$CTX" -name __pycache__ -prune -exec rm -rf {} +
# pip's certificate bundle on this machine (the package index is reached through it).
CA=${PIP_CERT:-$("$REPO/.venv/bin/python" -m pip config get global.cert 2>/dev/null || true)}
if [ -n "$CA" ] && [ -f "$CA" ]; then cp "$CA" "$CTX/deploy/build-ca/host.crt"; fi
t0=$(date +%s)
# The build's RUN steps reach the package index through the host's network (no docker0 here).
docker build --network host -q -f "$CTX/deploy/Dockerfile" -t "$IMAGE" "$CTX" >"$WORK/build.log" 2>&1 \
  || { say "ERROR: the image did not build:"; tail -20 "$WORK/build.log"; exit 1; }
docker image prune -f >/dev/null 2>&1 || true  # earlier builds' layers: the cache stays one image's size
SIZE=$(docker image inspect -f '{{.Size}}' "$IMAGE")
say "image $IMAGE built in $(( $(date +%s) - t0 )) s: $(( SIZE / 1000000 )) MB"

# -- a run ----------------------------------------------------------------------------------------
RUN_DIR=$WORK/run
RESULTS_DIR=$WORK/results
mkdir -p "$RESULTS_DIR/recording"
RUN_ID=compose-$$
"$REPO/.venv/bin/python" - "$WORK/given.json" "$N_ROBOTS" "$RUN_ID" <<'PY'
import sys
from pathlib import Path
from orchestrator.run_options import RunRequest, resolve
resolve(RunRequest(robots=int(sys.argv[2]), seed=7, run_id=sys.argv[3], time_limit_s=120.0)).save(Path(sys.argv[1]))
PY
"$REPO/.venv/bin/gather3d" credentials --config "$WORK/given.json" --out "$RUN_DIR" >/dev/null
chown -R 10001:10001 "$RUN_DIR" "$RESULTS_DIR"
# The observer's web viewer, published on the host's loopback: ports free now (not 9090/9091, which
# a user's own viewer may hold), polled from the host while the run records.
read -r WEB_PORT WEB_GRPC_PORT < <("$REPO/.venv/bin/python" -c '
import socket
socks = [socket.socket() for _ in range(2)]
for s in socks:
    s.bind(("127.0.0.1", 0))
print(*(s.getsockname()[1] for s in socks))')
printf 'RUN_DIR=%s\nRESULTS_DIR=%s\nRUN_ID=%s\nGATHER3D_IMAGE=%s\nWEB_VIEWER_PORT=%s\nWEB_VIEWER_GRPC_PORT=%s\n' \
  "$RUN_DIR" "$RESULTS_DIR" "$RUN_ID" "$IMAGE" "$WEB_PORT" "$WEB_GRPC_PORT" >"$WORK/compose.env"
"$REPO/.venv/bin/python" - "$WEB_PORT" "$WORK/web.html" <<'PY' &
import sys, time, urllib.request
deadline = time.monotonic() + 600
while time.monotonic() < deadline:
    try:
        page = urllib.request.urlopen(f"http://127.0.0.1:{sys.argv[1]}/", timeout=2).read()
    except OSError:
        time.sleep(0.2)
        continue
    open(sys.argv[2], "wb").write(page)
    break
PY
WEB_POLL_PID=$!
say "docker-compose up: $N_ROBOTS robot replicas"
t0=$(date +%s.%N)
set +e
# shellcheck disable=SC2046
env $(cat "$WORK/compose.env") timeout 600 docker-compose -p "$PROJECT" -f deploy/compose.yaml up \
  --scale robot="$N_ROBOTS" --exit-code-from driver >"$WORK/compose.log" 2>&1
code=$?
set -e
t1=$(date +%s.%N)
kill "$WEB_POLL_PID" 2>/dev/null || true
wait "$WEB_POLL_PID" 2>/dev/null || true
if [ $code -ne 0 ]; then
  say "ERROR: the driver exited $code"; tail -40 "$WORK/compose.log"; exit 1
fi
if ! grep -q "Rerun" "$WORK/web.html" 2>/dev/null; then
  say "ERROR: the observer's web viewer was not reachable at http://127.0.0.1:$WEB_PORT/ during the run"
  grep -i "web viewer" "$WORK/compose.log" | tail -3; exit 1
fi
say "the observer's web viewer answered on the host at http://127.0.0.1:$WEB_PORT/ while the run recorded"
"$REPO/.venv/bin/python" - "$RESULTS_DIR/run/summary.json" "$N_ROBOTS" "$t0" "$t1" <<'PY'
import json, sys
s = json.load(open(sys.argv[1]))
n = int(sys.argv[2])
assert s["gathered"] is True, s.get("orchestrator")
assert s["n_robots"] == n and s["alive"] == n, (s["n_robots"], s["alive"])
up_to_end = float(sys.argv[4]) - float(sys.argv[3])
print(f"compose-test: gathered: {n} robots, up -> gathered and down {up_to_end:.1f} s "
      f"(ready {s['orchestrator']['ready_s']:.1f} s, gathered at t {s['gathered_t_s']:.2f} s of the run)")
PY
test -s "$RESULTS_DIR/recording/recording.rrd" || { say "ERROR: no recording"; exit 1; }
say "OK"
