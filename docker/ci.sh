#!/usr/bin/env bash
# The containers for real: build a Debian base image and the brnes image with podman, run the
# compose swarm and its secured variant to the end, check their run folders, tear it all down.
#
#   docker/ci.sh              # as root, from anywhere; .ci/run calls it after the test suite
#
# No container registry can be reached here, so there is no python:3.11-slim: the base image is
# made with mmdebstrap from this machine's own apt sources (and trusts the CA certificates this
# machine trusts for its package traffic), then passed to the Dockerfile as BASE. The base is
# kept as localhost/brnes-base:bookworm for the next run; everything else goes.
# Variables: BRNES_EPISODES (5) the runs' length; PYTHON (.venv/bin/python) the checker's Python.
set -euo pipefail
ROOT=$(cd "$(dirname "$0")/.." && pwd)
EPISODES=${BRNES_EPISODES:-5}
PY=${PYTHON:-$ROOT/.venv/bin/python}
BASE=localhost/brnes-base:bookworm
PROJECT=brnes-ci
WAIT_S=300  # per swarm: a bound against a hang, not a figure
WORK=$(mktemp -d /tmp/brnes-containers.XXXXXX)
START=$SECONDS
stage() { printf '== containers: %s (%d s)\n' "$*" $((SECONDS - START)); }
quietly() { "$@" >"$WORK/step.log" 2>&1 || { local code=$?; cat "$WORK/step.log" >&2; return "$code"; }; }

# -- tools ------------------------------------------------------------------------------------
stage "tools"
if ! command -v podman >/dev/null || ! command -v mmdebstrap >/dev/null; then
  # crun fails on this kind of machine's hybrid cgroups: runc is the runtime (containers.conf below)
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
    podman crun runc conmon fuse-overlayfs slirp4netns netavark aardvark-dns uidmap catatonit \
    iptables mmdebstrap ca-certificates >/dev/null
fi
COMPOSE_VENV=/var/cache/brnes-containers/compose-venv
if [ ! -x "$COMPOSE_VENV/bin/podman-compose" ]; then
  python3 -m venv "$COMPOSE_VENV"
  "$COMPOSE_VENV/bin/pip" install -q 'podman-compose==1.6.0' >"$WORK/pip.log" 2>&1 || { cat "$WORK/pip.log"; exit 1; }
fi
COMPOSE=("$COMPOSE_VENV/bin/podman-compose" -p "$PROJECT")

# runc, cgroupfs, file events, netavark (podman 4.3 would pick CNI, whose plugins are not installed); ulimits the machine's hard limits allow (the default nofile is
# above them; nproc 65536 fails, 32768 works)
cat > "$WORK/containers.conf" <<'EOF'
[containers]
default_ulimits = ["nofile=20000:20000", "nproc=32768:32768"]

[network]
network_backend = "netavark"

[engine]
runtime = "runc"
cgroup_manager = "cgroupfs"
events_logger = "file"
EOF
export CONTAINERS_CONF=$WORK/containers.conf

SECURE_VOLUMES=(brnes-ca brnes-env brnes-agent-{0..4})
teardown() {
  local code=$?
  for file in compose.yaml compose.secure.yaml; do
    BRNES_RUNS=$WORK/runs "${COMPOSE[@]}" -f "$ROOT/docker/$file" down -t 5 >/dev/null 2>&1 || true
  done
  podman volume rm -f "${SECURE_VOLUMES[@]}" >/dev/null 2>&1 || true
  podman rmi -f localhost/brnes >/dev/null 2>&1 || true
  rm -rf "$WORK"
  exit "$code"
}
trap teardown EXIT

# -- the base image and the brnes image -------------------------------------------------------
if ! podman image exists "$BASE"; then
  stage "base image (mmdebstrap, from this machine's apt sources)"
  sources=""
  for f in /etc/apt/sources.list.d/*.sources /etc/apt/sources.list; do
    [ -s "$f" ] && { sources=$f; break; }
  done
  [ -n "$sources" ] || { echo "no apt sources on this machine for mmdebstrap" >&2; exit 1; }
  hooks=()
  if compgen -G "/usr/local/share/ca-certificates/*.crt" >/dev/null; then
    hooks=(--customize-hook='copy-in /usr/local/share/ca-certificates /usr/local/share'
           --customize-hook='chroot "$1" update-ca-certificates')
  fi
  quietly mmdebstrap --variant=minbase --include=python3,python3-venv,python3-pip,ca-certificates \
    "${hooks[@]}" bookworm "$WORK/rootfs.tar" "$sources"
  podman import -q "$WORK/rootfs.tar" "$BASE" >/dev/null
  rm -f "$WORK/rootfs.tar"
fi
stage "brnes image"
podman build --build-arg "BASE=$BASE" -f "$ROOT/docker/Dockerfile" -t localhost/brnes "$ROOT" >"$WORK/build.log" 2>&1 ||
  { tail -40 "$WORK/build.log" >&2; exit 1; }

# -- the swarms -------------------------------------------------------------------------------
run_swarm() {  # compose file, run folder name: up, wait for the environment to end, check, down
  local file=$ROOT/docker/$1 run=$WORK/runs/$2
  export BRNES_RUNS=$WORK/runs BRNES_EPISODES=$EPISODES
  "${COMPOSE[@]}" -f "$file" up -d >"$WORK/$2-up.log" 2>&1 || { cat "$WORK/$2-up.log"; return 1; }
  local code
  code=$(timeout "$WAIT_S" podman wait "${PROJECT}_env_1") || code="no exit within $WAIT_S s"
  if [ "$code" != 0 ] || ! "$PY" "$ROOT/docker/check_run.py" "$run"; then
    echo "the $2 swarm failed (environment: $code); its logs:" >&2
    "${COMPOSE[@]}" -f "$file" logs >&2 || true
    return 1
  fi
  "${COMPOSE[@]}" -f "$file" down -t 5 >/dev/null 2>&1
}

mkdir -p "$WORK/runs"
stage "compose swarm: router, environment, 5 agents, $EPISODES episodes"
run_swarm compose.yaml demo

stage "secured compose swarm: credentials into volumes, the environment on tls/"
for v in "${SECURE_VOLUMES[@]}"; do podman volume create "$v" >/dev/null; done
quietly podman run --rm -v brnes-ca:/ca -v brnes-env:/own localhost/brnes \
  creds /ca/authority --new --name env --out /own/creds
for k in 0 1 2 3 4; do
  quietly podman run --rm -v brnes-ca:/ca -v "brnes-agent-$k:/own" localhost/brnes \
    creds /ca/authority --id "$k" --out /own/creds
done
run_swarm compose.secure.yaml demo-secure

stage "done"
