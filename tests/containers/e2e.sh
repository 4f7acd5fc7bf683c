#!/usr/bin/env bash
# The containers end to end, on a machine without Docker Hub: build the project's image and fly
# the paper mission under compose, then leave the machine as it was.
#
#   sudo tests/containers/e2e.sh          # .ci/run calls it after `make acceptance`
#
# 1. install   Debian's docker.io, docker-compose (v1), debootstrap, iptables, nftables (if missing)
# 2. dockerd   its own engine: data and exec roots, pidfile and socket in a temp folder; its pid
#              recorded; containers may not reach anything outside the machine (a DOCKER-USER
#              DROP rule on the interface of the default route)
# 3. base      a Debian bookworm made by `debootstrap --variant=minbase` from the mirror apt uses,
#              `docker import`ed (nothing is pulled from Docker Hub)
# 4. image     the Dockerfile on that base (BASE build argument; Debian's python3 in a venv), with
#              the legacy builder and --network host (the build needs the package registries;
#              the host's extra CA certificates are handed to it in docker/ca-certificates/)
# 5. one-shot  `docker run --rm IMAGE validate mission_files/paper.yaml` and a 5 s `simulate`
# 6. compose   the paper mission, SWARM_DURATION_S (15) s of it (SWARM_SET="duration_s=..."),
#              with docker-compose.yml + docker-compose.local.yml (the router is `swarm router`
#              from the image): every service must exit 0
# 7. recording tests/containers/check_recording.py in the image: one scene per step, and
#              `swarm replay` of run.mcap equal to the recorded states
# 8. teardown  (a trap, whatever happened) containers, dockerd and its containerd by pid, the
#              bridges it made, its iptables rules, chains and nft tables, IP forwarding and the
#              FORWARD policy as they were, the temp folder; then checks that no process, bridge,
#              mount or firewall rule is left behind (a leftover fails the test)
#
# Where Docker cannot run (not root, not Linux, no iptables, a Docker engine already running,
# nothing installable, dockerd not starting) it prints SKIP and the reason, and exits 0.
# Prints each phase's duration at the end. SWARM_E2E_KEEP=1 keeps the temp folder (logs, run).
set -uo pipefail

REPO=$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)
DURATION_S=${SWARM_DURATION_S:-15}
SUITE=bookworm
IMAGE=dnmpc-swarm:latest          # the name docker-compose.yml uses (in this test's own engine)
BASE_IMAGE=swarm-e2e-base:$SUITE
PROJECT=swarm-e2e
CERT_PREFIX=e2e-host-
T0=$(date +%s)

log() { printf '[e2e %4ss] %s\n' "$(($(date +%s) - T0))" "$*"; }
skip() { log "SKIP: $*"; exit 0; }
SKIP_REASON=""
skip_engine() { SKIP_REASON=$*; exit 0; }  # once dockerd was started: the teardown still runs
die() { log "FAILED: $*"; FAILED=1; exit 1; }

# ---- phases and their durations -----------------------------------------------------------------
PHASES=()
PHASE=""
PHASE_START=0
phase() {
    local now
    now=$(date +%s)
    [ -n "$PHASE" ] && PHASES+=("$(printf '%-10s %4d s' "$PHASE" "$((now - PHASE_START))")")
    PHASE=$1
    PHASE_START=$now
    [ -n "$PHASE" ] && log "== $PHASE"
}

# ---- can Docker run here? ---------------------------------------------------------------------
[ "$(uname -s)" = Linux ] || skip "Docker's engine needs Linux"
[ "$(id -u)" = 0 ] || skip "starting dockerd needs root"
[ -e /sys/class/net/docker0 ] && skip "a docker0 bridge exists already (another Docker engine on this machine)"

phase install
need=()
command -v dockerd >/dev/null || need+=(docker.io)
command -v docker-compose >/dev/null || need+=(docker-compose)
command -v debootstrap >/dev/null || need+=(debootstrap)
command -v iptables >/dev/null || need+=(iptables)
command -v nft >/dev/null || need+=(nftables)
if [ ${#need[@]} -gt 0 ]; then
    log "installing from Debian: ${need[*]}"
    { apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends "${need[@]}"; } \
        >/tmp/swarm-e2e-apt.log 2>&1 || skip "apt-get install ${need[*]} failed (see /tmp/swarm-e2e-apt.log)"
else
    log "docker.io, docker-compose, debootstrap, iptables, nftables: installed already"
fi
DOCKER=/usr/bin/docker             # Debian's client, of the engine's own release
COMPOSE=/usr/bin/docker-compose
for tool in dockerd "$DOCKER" "$COMPOSE" debootstrap iptables iptables-save nft; do
    command -v "$tool" >/dev/null || skip "$tool not found after installing"
done
iptables -w -L -n >/dev/null 2>&1 || skip "iptables does not work here: $(iptables -w -L -n 2>&1 | head -1)"

# ---- the machine as it was --------------------------------------------------------------------
WORK=$(mktemp -d /var/tmp/swarm-e2e.XXXXXX)
export DOCKER_HOST=unix://$WORK/docker.sock
SOCKET=$WORK/docker.sock
IP_FORWARD_BEFORE=$(cat /proc/sys/net/ipv4/ip_forward)
BRIDGE_NF_BEFORE=absent
[ -e /proc/sys/net/bridge/bridge-nf-call-iptables ] && BRIDGE_NF_BEFORE=$(cat /proc/sys/net/bridge/bridge-nf-call-iptables)
links() { ip -o link show type "$1" | awk -F': ' '{print $2}' | sed 's/@.*//' | sort; }
BRIDGES_BEFORE=$(links bridge)
VETHS_BEFORE=$(links veth)
NFT_TABLES_BEFORE=$(nft list tables 2>/dev/null | sort)
for table in filter nat mangle raw; do
    iptables-save -t "$table" 2>/dev/null | grep -E '^(-A|:)' | sed 's/ \[[0-9]*:[0-9]*\]$//' | sort >"$WORK/iptables.$table.before"
done
OUTWARD=$(ip route show default | awk '/^default/ {for (i = 1; i < NF; i++) if ($i == "dev") {print $(i + 1); exit}}')
DOCKERD_PID=""
CONTAINERD_PIDS=""
COMPOSE_UP=0
FAILED=0
CERTS_COPIED=()
CHECKS=()

compose() {
    "$COMPOSE" --ansi never -p "$PROJECT" --project-directory "$REPO" \
        -f "$REPO/docker-compose.yml" -f "$REPO/docker-compose.local.yml" "$@"
}

pid_alive() { [ -n "$1" ] && kill -0 "$1" 2>/dev/null; }

stop_pid() {  # TERM, then KILL after $2 s
    local pid=$1 wait_s=$2 i
    pid_alive "$pid" || return 0
    kill -TERM "$pid" 2>/dev/null
    for ((i = 0; i < wait_s * 10; i++)); do pid_alive "$pid" || return 0; sleep 0.1; done
    log "pid $pid ignored SIGTERM for ${wait_s} s: SIGKILL"
    kill -KILL "$pid" 2>/dev/null
    sleep 0.5
}

restore_iptables() {
    local table line chain policy
    for table in filter nat mangle raw; do
        iptables-save -t "$table" 2>/dev/null | grep -E '^-A' | sort >"$WORK/iptables.$table.rules.after"
        grep -E '^-A' "$WORK/iptables.$table.before" >"$WORK/iptables.$table.rules.before"
        # the rules that were not there before, deleted one by one (a jump first, then its chain)
        comm -13 "$WORK/iptables.$table.rules.before" "$WORK/iptables.$table.rules.after" | while read -r line; do
            eval "iptables -w -t $table -D ${line#-A }" 2>/dev/null
        done
        # the chains that were not there before
        iptables-save -t "$table" 2>/dev/null | grep -E '^:' | while read -r chain policy _; do
            chain=${chain#:}
            if grep -q "^:$chain " "$WORK/iptables.$table.before"; then
                # a built-in chain: its policy as it was (dockerd sets FORWARD to DROP)
                before=$(awk -v c=":$chain" '$1 == c {print $2}' "$WORK/iptables.$table.before")
                [ "$policy" != "-" ] && [ "$before" != "$policy" ] && iptables -w -t "$table" -P "$chain" "$before"
            elif [ "$policy" = "-" ]; then
                iptables -w -t "$table" -F "$chain" 2>/dev/null
                iptables -w -t "$table" -X "$chain" 2>/dev/null
            else
                # a built-in chain of a table that did not exist before: ACCEPT, as without the table
                [ "$policy" != ACCEPT ] && iptables -w -t "$table" -P "$chain" ACCEPT
            fi
        done
    done
    # nft tables that iptables-nft created for dockerd (and that hold nothing now)
    comm -13 <(echo "$NFT_TABLES_BEFORE") <(nft list tables 2>/dev/null | sort) | while read -r _ family name; do
        [ -n "$name" ] && nft delete table "$family" "$name" 2>/dev/null
    done
}

leftovers() {  # prints what is left behind, nothing if the machine is as it was
    local table
    [ -n "$DOCKERD_PID" ] && pid_alive "$DOCKERD_PID" && echo "dockerd (pid $DOCKERD_PID) is running"
    for pid in $CONTAINERD_PIDS; do pid_alive "$pid" && echo "containerd (pid $pid) is running"; done
    # any process whose command line names this test's temp folder (containerd, shims, dockerd)
    for pid in $(pgrep -f -- "$WORK" 2>/dev/null); do
        [ "$pid" != $$ ] && [ "$pid" != "$BASHPID" ] && echo "process $pid: $(tr '\0' ' ' </proc/"$pid"/cmdline 2>/dev/null | cut -c1-120)"
    done
    comm -13 <(echo "$BRIDGES_BEFORE") <(links bridge) | sed 's/^/bridge left: /'
    comm -13 <(echo "$VETHS_BEFORE") <(links veth) | sed 's/^/veth left: /' 
    for table in filter nat mangle raw; do
        iptables-save -t "$table" 2>/dev/null | grep -E '^(-A|:)' | sed 's/ \[[0-9]*:[0-9]*\]$//' | sort >"$WORK/iptables.$table.end"
        # a table that exists now only with built-in chains at ACCEPT and no rule is as if absent
        if [ ! -s "$WORK/iptables.$table.before" ] && ! grep -qvE '^:[A-Z]+ ACCEPT$' "$WORK/iptables.$table.end"; then
            continue
        fi
        diff "$WORK/iptables.$table.before" "$WORK/iptables.$table.end" | grep -E '^[<>]' | sed "s/^/iptables -t $table: /"
    done
    comm -13 <(echo "$NFT_TABLES_BEFORE") <(nft list tables 2>/dev/null | sort) | sed 's/^/nft table left: /'
    [ "$(cat /proc/sys/net/ipv4/ip_forward)" = "$IP_FORWARD_BEFORE" ] || echo "net.ipv4.ip_forward is $(cat /proc/sys/net/ipv4/ip_forward), was $IP_FORWARD_BEFORE"
    findmnt -rn -o TARGET 2>/dev/null | grep -F -- "$WORK" | sed 's/^/mount left: /'
    for crt in "${CERTS_COPIED[@]}"; do [ -e "$crt" ] && echo "certificate copy left: $crt"; done
}

teardown() {
    local status=$? left
    trap - EXIT INT TERM
    [ "$FAILED" = 1 ] && status=1
    [ -n "$PHASE" ] && [ "$PHASE" != teardown ] && [ "$status" != 0 ] && log "phase $PHASE failed"
    phase teardown
    if [ "$COMPOSE_UP" = 1 ] && [ -S "$SOCKET" ]; then
        timeout 120 "$COMPOSE" --ansi never -p "$PROJECT" --project-directory "$REPO" -f "$REPO/docker-compose.yml" \
            -f "$REPO/docker-compose.local.yml" down -v --remove-orphans -t 10 >"$WORK/compose-down.log" 2>&1 ||
            log "compose down failed: the containers are removed one by one"
    fi
    if [ -S "$SOCKET" ] && pid_alive "$DOCKERD_PID"; then
        ids=$(timeout 30 "$DOCKER" ps -aq 2>/dev/null)
        [ -n "$ids" ] && timeout 60 "$DOCKER" rm -f $ids >/dev/null 2>&1
        nets=$(timeout 30 "$DOCKER" network ls -q --filter type=custom 2>/dev/null)
        [ -n "$nets" ] && timeout 30 "$DOCKER" network rm $nets >/dev/null 2>&1
    fi
    stop_pid "$DOCKERD_PID" 30
    for pid in $CONTAINERD_PIDS; do stop_pid "$pid" 10; done
    # processes of this engine still alive (shims of a container dockerd lost track of): by pid
    for pid in $(pgrep -f -- "$WORK/" 2>/dev/null); do
        [ "$pid" != $$ ] && [ "$pid" != "$BASHPID" ] && stop_pid "$pid" 5
    done
    # the bridges this engine made (docker0, br-<network>), and container ends of veth pairs
    comm -13 <(echo "$BRIDGES_BEFORE") <(links bridge) | while read -r bridge; do
        case $bridge in docker0 | br-*) ip link delete "$bridge" && log "bridge $bridge deleted" ;; esac
    done
    restore_iptables
    echo "$IP_FORWARD_BEFORE" >/proc/sys/net/ipv4/ip_forward
    if [ "$BRIDGE_NF_BEFORE" != absent ]; then
        echo "$BRIDGE_NF_BEFORE" >/proc/sys/net/bridge/bridge-nf-call-iptables 2>/dev/null
    elif [ -e /proc/sys/net/bridge/bridge-nf-call-iptables ]; then
        # dockerd loaded br_netfilter (a kernel module stays loaded): bridged traffic past
        # iptables no more, as without it
        for f in /proc/sys/net/bridge/bridge-nf-call-iptables /proc/sys/net/bridge/bridge-nf-call-ip6tables; do
            echo 0 >"$f" 2>/dev/null
        done
        log "br_netfilter stays loaded (dockerd loaded it), net.bridge.bridge-nf-call-ip*tables set to 0"
    fi
    findmnt -rn -o TARGET 2>/dev/null | grep -F -- "$WORK" | sort -r | while read -r mount; do umount -l "$mount"; done
    for crt in "${CERTS_COPIED[@]}"; do rm -f "$crt"; done
    left=$(leftovers)  # compared with the state kept in $WORK, so before it goes
    mkdir -p /tmp/swarm-e2e-logs && cp "$WORK"/*.log /tmp/swarm-e2e-logs/ 2>/dev/null
    if [ "${SWARM_E2E_KEEP:-0}" = 1 ]; then
        log "kept $WORK"
    else
        rm -rf "$WORK"
        [ -e "$WORK" ] && left+=$'\n'"temp folder left: $WORK"
    fi
    left=$(echo "$left" | sed '/^$/d')
    phase ""
    echo
    echo "container test: phase durations (total $(($(date +%s) - T0)) s)"
    printf '  %s\n' "${PHASES[@]}"
    echo "checks:"
    printf '  %s\n' "${CHECKS[@]}"
    if [ -n "$left" ]; then
        echo "left behind:"
        echo "$left" | sed 's/^/  /'
        status=1
    else
        echo "left behind: nothing (no process, bridge, veth, mount, iptables rule/chain, nft table; ip_forward $IP_FORWARD_BEFORE as before)"
    fi
    echo "logs: /tmp/swarm-e2e-logs/"
    if [ -n "$SKIP_REASON" ] && [ "$status" = 0 ]; then
        echo "container test: SKIPPED: $SKIP_REASON"
    elif [ "$status" = 0 ]; then
        echo "container test: PASSED"
    else
        echo "container test: FAILED"
    fi
    exit "$status"
}
trap teardown EXIT
trap 'exit 130' INT TERM

# ---- dockerd ------------------------------------------------------------------------------------
phase dockerd
rm -rf /tmp/swarm-e2e-logs
dockerd --data-root "$WORK/data" --exec-root "$WORK/exec" --pidfile "$WORK/docker.pid" \
    -H "unix://$SOCKET" >"$WORK/dockerd.log" 2>&1 &
DOCKERD_PID=$!
log "dockerd pid $DOCKERD_PID, socket $SOCKET"
for ((i = 0; i < 600; i++)); do
    "$DOCKER" info >/dev/null 2>&1 && break
    pid_alive "$DOCKERD_PID" || break
    sleep 0.1
done
if ! "$DOCKER" info >/dev/null 2>&1; then
    # a skip, not a failure: this machine cannot run Docker (the teardown still cleans up)
    skip_engine "dockerd did not start: $(grep -E 'level=(error|fatal)|failed' "$WORK/dockerd.log" | tail -1 | cut -c1-300)"
fi
CONTAINERD_PIDS=$(pgrep -P "$DOCKERD_PID" 2>/dev/null | tr '\n' ' ')
log "dockerd $("$DOCKER" version -f '{{.Server.Version}}'), its containerd: pid(s) ${CONTAINERD_PIDS:-none}"
if [ -n "$OUTWARD" ]; then
    iptables -w -I DOCKER-USER -o "$OUTWARD" -j DROP || die "could not add the DOCKER-USER rule"
    log "containers may not leave the machine: iptables -I DOCKER-USER -o $OUTWARD -j DROP"
else
    log "no default route: nothing outside the machine to block"
fi

# ---- the base image -----------------------------------------------------------------------------
phase base
MIRROR=$(cat /etc/apt/sources.list /etc/apt/sources.list.d/*.list /etc/apt/sources.list.d/*.sources 2>/dev/null |
    grep -v '^\s*#' | grep -oE 'https?://[^ ]+/debian/?( |$)' | head -1 | tr -d ' ')
MIRROR=${MIRROR:-http://deb.debian.org/debian}
log "debootstrap --variant=minbase $SUITE from $MIRROR"
debootstrap --variant=minbase "$SUITE" "$WORK/rootfs" "$MIRROR" >"$WORK/debootstrap.log" 2>&1 ||
    die "debootstrap failed: $(tail -3 "$WORK/debootstrap.log")"
tar -C "$WORK/rootfs" -c . | "$DOCKER" import - "$BASE_IMAGE" >/dev/null || die "docker import failed"
rm -rf "$WORK/rootfs"
log "base image $BASE_IMAGE: $("$DOCKER" image inspect -f '{{.Size}}' "$BASE_IMAGE" | awk '{printf "%.0f MB", $1 / 1e6}')"

# ---- the project's image ------------------------------------------------------------------------
phase image
for crt in /usr/local/share/ca-certificates/*.crt; do
    [ -e "$crt" ] || continue
    copy="$REPO/docker/ca-certificates/$CERT_PREFIX${crt##*/}"
    cp "$crt" "$copy" && CERTS_COPIED+=("$copy")
done
log "extra CA certificates for the build: ${#CERTS_COPIED[@]}"
DOCKER_BUILDKIT=0 "$DOCKER" build --pull=false --network host --build-arg "BASE=$BASE_IMAGE" \
    -t "$IMAGE" "$REPO" >"$WORK/build.log" 2>&1 || die "docker build failed: $(tail -5 "$WORK/build.log")"
for crt in "${CERTS_COPIED[@]}"; do rm -f "$crt"; done
SIZE=$("$DOCKER" image inspect -f '{{.Size}}' "$IMAGE" | awk '{printf "%.0f MB", $1 / 1e6}')
log "image $IMAGE: $SIZE"
CHECKS+=("image built on $BASE_IMAGE: $SIZE")
if "$DOCKER" run --rm --entrypoint sh "$IMAGE" -c 'command -v gcc cc || ls /var/lib/apt/lists/*_Packages 2>/dev/null | head -1' | grep -q .; then
    die "the image keeps a compiler or apt lists"
fi
CHECKS+=("no compiler and no apt lists in the image")
"$DOCKER" run --rm --entrypoint sh "$IMAGE" -c 'ls /usr/local/share/ca-certificates/'"$CERT_PREFIX"'* 2>/dev/null' | grep -q . &&
    die "the build's extra CA certificates are still trusted in the image"

# ---- one-shot commands on the image -------------------------------------------------------------
phase one-shot
if [ -n "$OUTWARD" ]; then
    target=$(getent ahostsv4 deb.debian.org | awk '{print $1; exit}')
    if [ -n "$target" ]; then
        if "$DOCKER" run --rm --entrypoint python3 "$IMAGE" -c \
            "import socket; socket.create_connection(('$target', 80), timeout=5)" >/dev/null 2>&1; then
            die "a container reached $target:80 outside the machine"
        fi
        CHECKS+=("a container cannot reach outside the machine ($target:80 dropped by DOCKER-USER)")
    fi
fi
"$DOCKER" run --rm "$IMAGE" validate mission_files/paper.yaml >"$WORK/validate.log" 2>&1 ||
    die "docker run $IMAGE validate mission_files/paper.yaml: $(tail -3 "$WORK/validate.log")"
CHECKS+=("docker run --rm IMAGE validate mission_files/paper.yaml: exit 0")
"$DOCKER" run --rm "$IMAGE" simulate mission_files/paper.yaml --set duration_s=5 --out /tmp/sim --no-plots \
    >"$WORK/simulate.log" 2>&1 || die "docker run $IMAGE simulate --set duration_s=5: $(tail -5 "$WORK/simulate.log")"
CHECKS+=("docker run --rm IMAGE simulate mission_files/paper.yaml --set duration_s=5: exit 0")

# ---- the paper mission under compose ------------------------------------------------------------
phase compose
RUNS=$REPO/runs/compose
if [ -e "$RUNS" ]; then
    mv "$RUNS" "$RUNS.before-e2e.$(date +%s)" && log "moved the existing $RUNS aside"
fi
"$COMPOSE" version --short >/dev/null
compose config -q || die "docker-compose config rejects docker-compose.yml + docker-compose.local.yml"
CHECKS+=("docker-compose $("$COMPOSE" version --short) config accepts docker-compose.yml + docker-compose.local.yml")
COMPOSE_UP=1
SWARM_SET="duration_s=$DURATION_S" compose up -d --no-build >"$WORK/compose-up.log" 2>&1 ||
    die "docker-compose up: $(tail -5 "$WORK/compose-up.log")"
SERVICES=$(compose config --services | grep -vx router)
deadline=$(($(date +%s) + 600))
while :; do
    running=0
    for service in $SERVICES; do
        id=$(compose ps -q "$service")
        state=$("$DOCKER" inspect -f '{{.State.Status}}' "$id" 2>/dev/null)
        [ "$state" = exited ] || running=1
    done
    [ "$running" = 0 ] && break
    [ "$(date +%s)" -gt "$deadline" ] && die "the compose run did not end within 600 s"
    sleep 2
done
compose stop -t 10 router >/dev/null 2>&1
compose logs --no-color >"$WORK/compose.log" 2>&1
bad=0
for service in router $SERVICES; do
    id=$(compose ps -q "$service")
    read -r code restarts < <("$DOCKER" inspect -f '{{.State.ExitCode}} {{.RestartCount}}' "$id")
    log "service $service: exit $code, restarted $restarts time(s)"
    [ "$code" = 0 ] || bad=1
    CHECKS+=("compose service $service: exit $code (restarts: $restarts)")
done
[ "$bad" = 0 ] || die "a compose service exited non-zero (logs: /tmp/swarm-e2e-logs/compose.log)"

# ---- the recording ------------------------------------------------------------------------------
phase recording
"$DOCKER" run --rm --network none -v "$REPO/tests/containers:/check:ro" -v "$RUNS:/run-dir" \
    --entrypoint python "$IMAGE" /check/check_recording.py /run-dir >"$WORK/recording.log" 2>&1
code=$?
sed 's/^/  /' "$WORK/recording.log"
[ "$code" = 0 ] || die "the recording check failed"
while read -r line; do CHECKS+=("$line"); done < <(grep -v '^recording: OK' "$WORK/recording.log")
log "results in $RUNS (run.mcap, replay/)"
exit 0
