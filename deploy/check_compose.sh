#!/usr/bin/env bash
# The deployment check on a real Docker engine: builds the images (deploy/images.sh), starts compose.yaml
# (the three units as containers, routers linked by mutual TLS, access control), and proves on the safety
# unit's router, with the probe of services/launcher/deploy_probe.py in its own container:
#   1. the first SafetyCommand within FIRST_S (30 s) of `docker-compose up`
#   2. SafetyCommand at 50 Hz once perception is live (mean of RATE_WINDOWS 1 s windows >= 49 Hz)
#   3. inference killed: a restrictive command (STOP/FAULT/SLOW for stale, missing or unhealthy input)
#      within the safety config's stale bound (watchdog.perception_period_ms x stale_periods of deploy/config/safety_cpu.yaml)
#   4. inference restarted: perception live again
#   5. an intruder container without the safety identity (a client of the sensor and gpu routers, the gpu
#      unit's certificate, a CA-signed certificate of an unknown name, no certificate) puts permissive
#      SafetyCommands and forged CAN frames: none reaches the safety unit, while its harmless control
#      messages do where its link is up (so a dead link cannot pass for a refusal)
#   6. everything stopped: no container, network or containerd shim of the check is left
# Prints each figure; exits 0 only when all of them held. Needs: root or the docker group, docker, compose
# (docker-compose 1.29 or `docker compose`), openssl, and what deploy/images.sh needs. If no Docker daemon
# answers and this runs as root, it starts dockerd (host networking only: --bridge=none --iptables=false)
# and stops it at the end. Env: FORKSENSE_CHECK_SKIP_BUILD=1 uses the images as they are.
set -euo pipefail

repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
project=forksense-check
image=forksense:edge
first_s="${FIRST_S:-30}"
live_s="${LIVE_S:-240}"          # first perception result: model load + a loaded 2-core box
rate_windows="${RATE_WINDOWS:-10}"
min_hz="${MIN_HZ:-49}"
# Reasons that say perception is missing or old: none of them once perception is live, one of them after
# inference died. Not SEMANTICS_STALE: on a CPU unit the labels are always older than the semantic bound
# (every geometric obstacle then counts as a possible person), so it says nothing about liveness there.
input_faults='NO_INPUT|STALE_INPUT|UPSTREAM_UNHEALTHY|INVALID_INPUT'
work="$(mktemp -d /tmp/forksense-check.XXXXXX)"
probe="$project-probe"
failures=()
started_dockerd=""
declare -A fig

say() { printf '[check %(%H:%M:%S)T] %s\n' -1 "$*" >&2; }
fail() { failures+=("$1"); say "FAIL: $1"; }
now() { date +%s.%N; }
elapsed() { awk -v a="$1" -v b="$2" 'BEGIN { printf "%.2f", b - a }'; }

compose_cmd() {
  if command -v docker-compose >/dev/null; then echo docker-compose
  elif docker compose version >/dev/null 2>&1; then echo "docker compose"
  else echo "check_compose.sh: neither docker-compose nor docker compose found" >&2; exit 2; fi
}
compose() { FORKSENSE_CERTS="$work/certs" $COMPOSE -p "$project" -f "$repo/compose.yaml" "$@"; }

ensure_dockerd() {
  docker info >/dev/null 2>&1 && return
  [ "$(id -u)" = 0 ] || { echo "check_compose.sh: no Docker daemon answers" >&2; exit 2; }
  say "starting dockerd (--bridge=none --iptables=false; log $work/dockerd.log)"
  dockerd --bridge=none --iptables=false --ip6tables=false --pidfile "$work/dockerd.pid" \
    >"$work/dockerd.log" 2>&1 </dev/null &
  started_dockerd=$!
  for _ in $(seq 60); do docker info >/dev/null 2>&1 && return; sleep 0.5; done
  echo "check_compose.sh: dockerd did not start (see $work/dockerd.log)" >&2; exit 2
}

make_unit_certs() {
  # The units' pairs and the CA certificate, in a folder of this run. The routers run as uid 10001 (the
  # image's forksense user): each key is made readable by that uid only. The CA key stays here.
  bash "$repo/deploy/certs/make_certs.sh" "$work/certs" sensor gpu safety intruder >/dev/null
  for unit in sensor gpu safety intruder; do
    chown 10001:10001 "$work/certs/$unit.key" && chmod 400 "$work/certs/$unit.key"
  done
}

# The first probe line of the given kind after time $2 whose fields match: `probe_line MODE AFTER`.
probe_line() {
  docker logs "$probe" 2>/dev/null | awk -v mode="$1" -v after="$2" -v faults="reasons=[^ ]*($input_faults)" '
    $2 <= after { next }
    mode == "first" && $1 == "first" { print; exit }
    mode == "restrictive" && ($1 == "change" || $1 == "window") && $0 ~ faults &&
      ($0 ~ /state=(STOP|FAULT|SLOW)/ || $0 ~ /SEMANTICS_STALE/) { print; exit }
    mode == "live" && ($1 == "change" || $1 == "window") && $0 !~ faults && $0 !~ /state=NONE/ { print; exit }'
}

wait_line() {  # MODE AFTER TIMEOUT_S: prints the line, or returns 1
  local end line
  end=$(awk -v t="$(now)" -v d="$3" 'BEGIN { printf "%.3f", t + d }')
  while awk -v t="$(now)" -v e="$end" 'BEGIN { exit !(t < e) }'; do
    line="$(probe_line "$1" "$2")"
    [ -n "$line" ] && { echo "$line"; return 0; }
    sleep 0.2
  done
  return 1
}

field() { tr ' ' '\n' <<<"$1" | sed -n "s/^$2=//p"; }

measure_rate() {  # the next RATE_WINDOWS windows after $1: mean, min, worst gap
  local after="$1" lines=""
  for _ in $(seq $((rate_windows + 5))); do
    lines="$(docker logs "$probe" 2>/dev/null | awk -v a="$after" '$1 == "window" && $2 > a' | head -n "$rate_windows")"
    [ "$(wc -l <<<"$lines")" -ge "$rate_windows" ] && break
    sleep 1
  done
  awk '{ for (i = 3; i <= NF; i++) { split($i, kv, "="); f[kv[1]] = kv[2] }
         n++; s += f["hz"]; if (n == 1 || f["hz"] < lo) lo = f["hz"]; if (f["max_gap_ms"] + 0 > gap) gap = f["max_gap_ms"] + 0 }
       END { if (n == 0) { print "0 0 0 0"; exit } printf "%.1f %.1f %d %d\n", s / n, lo, gap, n }' <<<"$lines"
}

stale_bound_s() {
  awk '/perception_period_ms:/ { p = $2 } /stale_periods:/ { k = $2 } /stale_floor_ms:/ { f = $2 }
       END { b = p * k; if (f > b) b = f; printf "%.2f", b / 1000 + 0.1 }' "$repo/deploy/config/safety_cpu.yaml"
}

cleanup() {
  set +e
  [ -n "${COMPOSE:-}" ] && compose down -v --remove-orphans >/dev/null 2>&1
  docker rm -f "$probe" "$project-intruder" >/dev/null 2>&1
  if [ -n "$started_dockerd" ]; then kill "$started_dockerd" 2>/dev/null; wait "$started_dockerd" 2>/dev/null; fi
  rm -rf "$work"
}
trap cleanup EXIT

step_build() {
  local t0
  if [ "${FORKSENSE_CHECK_SKIP_BUILD:-0}" = 1 ]; then say "build skipped"; return; fi
  t0=$(now)
  bash "$repo/deploy/images.sh" >"$work/images.log" 2>&1 || { cat "$work/images.log" >&2; fail "images.sh failed"; return 1; }
  fig[build_s]=$(elapsed "$t0" "$(now)")
  grep '^image ' "$work/images.log" >&2 || true
}

step_up() {
  local t_up line
  docker rm -f "$probe" >/dev/null 2>&1 || true
  # The probe first: it connects as soon as the safety router listens, so it sees the very first command.
  docker run -d --name "$probe" --network host "$image" -m services.launcher.deploy_probe watch \
    --connect tcp/127.0.0.1:7449 --timeout 120 >/dev/null
  t_up=$(now)
  compose up -d >"$work/up.log" 2>&1 || { cat "$work/up.log" >&2; fail "docker-compose up failed"; return 1; }
  if line="$(wait_line first "$t_up" "$((first_s + 30))")"; then
    fig[first_s]=$(elapsed "$t_up" "$(cut -d' ' -f2 <<<"$line")")
    say "first SafetyCommand after ${fig[first_s]} s: $line"
    awk -v a="${fig[first_s]}" -v b="$first_s" 'BEGIN { exit !(a <= b) }' || fail "first SafetyCommand after ${fig[first_s]} s > $first_s s"
  else
    fail "no SafetyCommand within $((first_s + 30)) s of up"; return 1
  fi
  if line="$(wait_line live "$t_up" "$live_s")"; then
    fig[live_s]=$(elapsed "$t_up" "$(cut -d' ' -f2 <<<"$line")")
    say "perception live after ${fig[live_s]} s: $line"
  else
    # The rate and the intruder do not need perception: they are still measured (from the first command).
    fail "perception not live within $live_s s of up"; T_LIVE="$(cut -d' ' -f2 <<<"$(probe_line first 0)")"
    return 2
  fi
  T_LIVE="$(cut -d' ' -f2 <<<"$line")"
}

step_rate() {
  read -r mean lo gap n <<<"$(measure_rate "$T_LIVE")"
  fig[rate]="$mean Hz mean over $n s (lowest window $lo Hz, longest gap $gap ms)"
  say "SafetyCommand rate: ${fig[rate]}"
  awk -v m="$mean" -v t="$min_hz" 'BEGIN { exit !(m >= t) }' || fail "SafetyCommand rate $mean Hz < $min_hz Hz"
}

step_kill_restart() {
  local id t_kill t_start line bound
  bound=$(stale_bound_s)
  id="$(compose ps -q inference)"
  t_kill=$(now)
  compose kill inference >/dev/null 2>&1
  if line="$(wait_line restrictive "$t_kill" 30)"; then
    fig[stop_s]=$(elapsed "$t_kill" "$(cut -d' ' -f2 <<<"$line")")
    fig[stop]="${fig[stop_s]} s (bound $bound s): $(field "$line" state) $(field "$line" reasons)"
    say "inference killed -> ${fig[stop]}"
    awk -v a="${fig[stop_s]}" -v b="$bound" 'BEGIN { exit !(a <= b) }' || fail "restrictive command after ${fig[stop_s]} s > $bound s"
  else
    fail "no restrictive command within 30 s of killing inference"
  fi
  [ "$(docker inspect -f '{{.State.Running}}' "$id")" = false ] || fail "inference was not down"
  t_start=$(now)
  compose start inference >/dev/null 2>&1
  if line="$(wait_line live "$t_start" "$live_s")"; then
    fig[recover_s]=$(elapsed "$t_start" "$(cut -d' ' -f2 <<<"$line")")
    say "inference restarted -> perception live after ${fig[recover_s]} s: $line"
  else
    fail "no recovery within $live_s s of restarting inference"
  fi
}

step_intruder() {
  local out t0 c=/run/intruder
  t0=$(now)
  # Its own CA-signed certificate of a name no router knows, and the gpu unit's pair (a compromised gpu
  # unit); never the safety unit's.
  out="$(docker run --rm --name "$project-intruder" --network host \
    -v "$work/certs/ca.pem:$c/ca.pem:ro" -v "$work/certs/intruder.pem:$c/intruder.pem:ro" \
    -v "$work/certs/intruder.key:$c/intruder.key:ro" -v "$work/certs/gpu.pem:$c/gpu.pem:ro" \
    -v "$work/certs/gpu.key:$c/gpu.key:ro" "$image" -m services.launcher.deploy_probe intrude --seconds 4 \
    --path sensor_tcp=tcp/127.0.0.1:7447 --path gpu_tcp=tcp/127.0.0.1:7448 \
    --path "gpu_identity=tls/localhost:7459,cert=$c/gpu,ca=$c/ca.pem" \
    --path "unknown_name=tls/localhost:7459,cert=$c/intruder,ca=$c/ca.pem" \
    --path "no_certificate=tls/localhost:7459,ca=$c/ca.pem")"
  sleep 2  # what is in flight arrives
  say "intruder: $(tr '\n' ';' <<<"$out")"
  local logs leaks controls
  logs="$(docker logs "$probe" 2>/dev/null | awk -v a="$t0" '$2 > a')"
  leaks=$(grep -c '^intruder_leak' <<<"$logs" || true)
  controls="$(grep '^intruder_control' <<<"$logs" | sed -n 's/.*key=fk\/fk1\/intruder\/\([a-z_]*\).*/\1/p' | LC_ALL=C sort -u | tr '\n' ' ')"
  fig[intruder]="leaked $leaks; control messages through from: ${controls:-none}; $(grep -c 'session=refused' <<<"$out") session(s) refused"
  say "intruder: ${fig[intruder]}"
  [ "$leaks" = 0 ] || fail "an intruder's SafetyCommand or CAN frame reached the safety unit"
  [ "$controls" = "gpu_identity gpu_tcp sensor_tcp " ] || fail "intruder control messages: '$controls' (links down?)"
  grep -q 'path=no_certificate session=refused' <<<"$out" || fail "a session without a certificate was not refused"
}

step_down() {
  local ids shims
  ids="$(compose ps -q; docker ps -aq --filter "name=^$probe\$")"
  compose down -v --remove-orphans >"$work/down.log" 2>&1 || fail "docker-compose down failed"
  docker rm -f "$probe" >/dev/null 2>&1 || true
  local left networks
  left="$(docker ps -aq --filter "label=com.docker.compose.project=$project"; docker ps -aq --filter "name=$project")"
  networks="$(docker network ls -q --filter "label=com.docker.compose.project=$project"; docker volume ls -q --filter "label=com.docker.compose.project=$project")"
  sleep 1  # a removed container's shim exits right after
  shims=0
  for id in $ids; do pgrep -f "containerd-shim.*$id" >/dev/null && shims=$((shims + 1)); done
  fig[left]="containers: $(wc -w <<<"$left"), networks/volumes: $(wc -w <<<"$networks"), shims: $shims"
  say "left running: ${fig[left]}"
  [ -z "$left$networks" ] && [ "$shims" = 0 ] || fail "left behind: ${fig[left]}"
}

report() {
  local size
  size=$(docker image inspect -f '{{.Size}}' "$image" 2>/dev/null | awk '{ printf "%.0f MB", $1 / 1e6 }')
  cat <<EOF
forksense compose check ($(nproc) cores, load $(cut -d' ' -f1-3 /proc/loadavg), $(docker version -f '{{.Server.Version}}' 2>/dev/null) / $COMPOSE)
  images.sh                        ${fig[build_s]:-skipped} s
  edge image                       $size
  up -> first SafetyCommand        ${fig[first_s]:--} s (goal <= $first_s s)
  up -> perception live            ${fig[live_s]:--} s
  SafetyCommand rate               ${fig[rate]:--}
  inference killed -> restrictive  ${fig[stop]:--}
  inference restarted -> live      ${fig[recover_s]:--} s
  intruder                         ${fig[intruder]:--}
  after down                       ${fig[left]:--}
EOF
  if [ "${#failures[@]}" -eq 0 ]; then echo "check_compose: PASS"; return 0; fi
  printf 'check_compose: FAIL: %s\n' "${failures[@]}"
  return 1
}

main() {
  COMPOSE="$(compose_cmd)"
  ensure_dockerd
  step_build || true
  make_unit_certs
  local up=0
  step_up || up=$?
  if [ "$up" != 1 ]; then
    step_rate
    [ "$up" = 0 ] && step_kill_restart
    step_intruder
  fi
  docker logs "$probe" >"$work/probe.log" 2>&1 || true
  [ -n "${FORKSENSE_CHECK_LOGS:-}" ] && { mkdir -p "$FORKSENSE_CHECK_LOGS"; cp "$work/probe.log" "$FORKSENSE_CHECK_LOGS/"; compose logs --no-color >"$FORKSENSE_CHECK_LOGS/compose.log" 2>&1 || true; }
  step_down
  report
}

main "$@"
