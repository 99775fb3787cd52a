#!/usr/bin/env bash
# The Docker image, really built and run: tests/docker/smoke.sh   (exit status 0 only if every check passed)
#
#  1. a Docker engine: the running one, else (as root) dockerd started here and stopped at the end;
#  2. the base image: $QUADGAIT_DOCKER_BASE (default quadgait-base:bookworm, made by make_base.sh
#     from Debian's packages when missing, since no image registry may be reachable);
#  3. the image built from the Dockerfile with --build-arg BASE;
#  4. every shared object of the image's venv has its system libraries (ldd);
#  5. the service run with host networking, bound to 127.0.0.1 on a free port (nothing published
#     elsewhere): /health, a walk with include.multibody and include.simulation, GET /robots/talos
#     (no absolute server path in it), the page /, the 3-D viewer (on a second free loopback port);
#  6. the container stopped and removed, the image too (QUADGAIT_DOCKER_KEEP=1 keeps it).
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
root=$(cd "$here/../.." && pwd)
base=${QUADGAIT_DOCKER_BASE:-quadgait-base:bookworm}
image=quadgait:smoke-$$
name=quadgait-smoke-$$
work=$(mktemp -d /tmp/quadgait-smoke.XXXXXX)
dockerd_pid=
container=
failed=0

say() { printf 'smoke: %s\n' "$*"; }
fail() { printf 'smoke: FAIL %s\n' "$*" >&2; failed=1; }

cleanup() {
  if [ -n "$container" ]; then
    if [ "$failed" != 0 ]; then
      say "container log (last 40 lines):"; docker logs --tail 40 "$container" 2>&1 | sed 's/^/  | /' || true
    fi
    docker rm -f "$container" >/dev/null 2>&1 || true
  fi
  if [ "${QUADGAIT_DOCKER_KEEP:-0}" != 1 ]; then docker rmi "$image" >/dev/null 2>&1 || true; fi
  if [ -n "$dockerd_pid" ]; then kill "$dockerd_pid" 2>/dev/null || true; wait "$dockerd_pid" 2>/dev/null || true; fi
  rm -rf "$work"
}
trap cleanup EXIT

# 1. the engine
if ! docker info >/dev/null 2>&1; then
  if [ "$(id -u)" = 0 ] && command -v dockerd >/dev/null; then
    # no bridge and no iptables rules: the container uses the host's network (loopback only)
    dockerd --bridge=none --iptables=false --ip6tables=false >"$work/dockerd.log" 2>&1 &
    dockerd_pid=$!
    for _ in $(seq 60); do docker info >/dev/null 2>&1 && break; sleep 1; done
  fi
  docker info >/dev/null 2>&1 || { fail "no Docker engine (Debian: apt-get install docker.io)"; exit 1; }
  say "dockerd started (pid $dockerd_pid)"
fi

# 2. the base
if ! docker image inspect "$base" >/dev/null 2>&1; then
  if [ "$base" = quadgait-base:bookworm ]; then
    say "making the base image $base with debootstrap"
    "$here/make_base.sh" "$base"
  else
    fail "base image $base is missing"; exit 1
  fi
fi

# 3. the image (host networking: apt and pip reach their registries as the host does)
t0=$(date +%s)
if ! docker build --network host --build-arg BASE="$base" -t "$image" "$root" >"$work/build.log" 2>&1; then
  tail -30 "$work/build.log" >&2; fail "docker build"; exit 1
fi
say "built $image from $base in $(( $(date +%s) - t0 )) s ($(docker image inspect -f '{{.Size}}' "$image") bytes)"

# 4. shared libraries: every .so of the venv resolves, its sibling folders counted (as its RPATH does)
missing=$(docker run --rm --network none --entrypoint sh "$image" -c '
  dirs=$(find /opt/venv -name "*.so*" -type f -printf "%h\n" | sort -u | tr "\n" ":")
  find /opt/venv -name "*.so*" -type f | while read -r f; do
    LD_LIBRARY_PATH="$dirs" ldd "$f" 2>/dev/null | grep "not found" | sed "s|^|$f: |"
  done | sort -u')
if [ -n "$missing" ]; then fail "shared libraries missing in the image:"; printf '%s\n' "$missing" >&2
else say "every shared object of the venv finds its libraries"; fi
docker run --rm --network none "$image" python -c "import pinocchio, mujoco; print('smoke: pinocchio', pinocchio.__version__, 'mujoco', mujoco.__version__)" \
  || fail "import pinocchio, mujoco"

# 5. the service, on loopback only
read -r port vport < <(python3 -c '
import socket
a, b = socket.socket(), socket.socket()
a.bind(("127.0.0.1", 0)); b.bind(("127.0.0.1", 0))
print(a.getsockname()[1], b.getsockname()[1])')
url="http://127.0.0.1:$port"
container=$(docker run -d --name "$name" --network host \
  -e QUADGAIT_HOST=127.0.0.1 -e QUADGAIT_PORT="$port" -e QUADGAIT_VIEWER_PORT="$vport" -e QUADGAIT_WORKERS=1 "$image")
t0=$(date +%s)
until curl -fsS "$url/api/v1/health" -o "$work/health.json" 2>/dev/null; do
  if [ "$(docker inspect -f '{{.State.Running}}' "$container")" != true ]; then fail "the container exited"; exit 1; fi
  if [ $(( $(date +%s) - t0 )) -gt 120 ]; then fail "no /health within 120 s"; exit 1; fi
  sleep 1
done
say "healthy on $url after $(( $(date +%s) - t0 )) s: $(cat "$work/health.json")"
# host networking shares the host's addresses: the service must listen on loopback only
if command -v ss >/dev/null; then
  listening=$(ss -Hltn "( sport = :$port or sport = :$vport )" | awk '{print $4}' | sort -u | tr '\n' ' ')
  if [ -n "$listening" ] && ! grep -qvE '^127\.0\.0\.1:' <<<"$(tr ' ' '\n' <<<"$listening" | sed '/^$/d')"; then
    say "ok  listening on loopback only: $listening"
  else fail "listening on: '$listening' (wanted 127.0.0.1 only)"; fi
fi

# check NAME FILE PYTHON-EXPRESSION: the expression on the JSON `d` must be true
check() {
  if python3 -c "import json, re, sys; d = json.load(open(sys.argv[1])); sys.exit(0 if ($3) else 1)" "$2"; then say "ok  $1"
  else fail "$1: $(head -c 600 "$2")"; fi
}

code=$(curl -sS -o "$work/walk.json" -w '%{http_code}' -H 'content-type: application/json' \
  -d '{"robot": "talos", "walk": {"steps": 4}, "include": {"multibody": true, "simulation": true}}' "$url/api/v1/walks")
if [ "$code" = 200 ]; then
  check "POST /walks with multibody and simulation" "$work/walk.json" \
    "len(d.get('zmp_multibody') or []) == len(d['t']) > 0 and d.get('joints') and d.get('simulation', {}).get('walked') is True"
  python3 -c "import json, sys; d = json.load(open(sys.argv[1])); m = d['metrics']; s = d['simulation']
print('smoke:     engine', d['engine'], '| samples', len(d['t']), '| multi-body ZMP error max [m]', m.get('multibody_zmp_error_max'),
      '| walked', s['walked'], '| cop_error_max [m]', s.get('cop_error_max'))" "$work/walk.json" || true
else
  fail "POST /walks with multibody and simulation: $code $(head -c 600 "$work/walk.json")"
fi

code=$(curl -sS -o "$work/talos.json" -w '%{http_code}' "$url/api/v1/robots/talos")
if [ "$code" = 200 ]; then
  check "GET /robots/talos" "$work/talos.json" "d['name'] == 'talos' and d['mass'] > 0 and len(d['joint_names']) > 0"
  check "no absolute path in /robots/talos (every path is a URL of /api/)" "$work/talos.json" \
    "all(p.startswith('/api/') for p in re.findall(r'\"(/[^\"]*)\"', json.dumps(d)))"
else
  fail "GET /robots/talos: $code $(head -c 600 "$work/talos.json")"
fi

code=$(curl -sS -o "$work/page.html" -w '%{http_code}' "$url/")
if [ "$code" = 200 ] && grep -qi '<html' "$work/page.html"; then say "ok  GET / (the page, $(wc -c <"$work/page.html") bytes)"
else fail "GET /: $code"; fi

code=$(curl -sS -o "$work/viewer.json" -w '%{http_code}' "$url/api/v1/viewer")
if [ "$code" = 200 ]; then
  check "GET /viewer (the 3-D viewer on its own loopback port)" "$work/viewer.json" "d['enabled'] is True and d['port'] == $vport"
  vcode=$(curl -sS -o "$work/viser.html" -w '%{http_code}' "http://127.0.0.1:$vport/" || true)
  if [ "$vcode" = 200 ]; then say "ok  the viewer's page on port $vport ($(wc -c <"$work/viser.html") bytes)"
  else fail "the viewer's page on port $vport: $vcode"; fi
else
  fail "GET /viewer: $code"
fi

# 6. stop
t0=$(date +%s)
docker stop -t 20 "$container" >/dev/null || fail "docker stop"
say "stopped in $(( $(date +%s) - t0 )) s (exit code $(docker inspect -f '{{.State.ExitCode}}' "$container"))"
if [ "$failed" = 0 ]; then say "PASS"; else say "FAILED"; fi
exit "$failed"
