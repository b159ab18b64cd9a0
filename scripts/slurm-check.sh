#!/usr/bin/env bash
# End-to-end check of `shearzone slurm` on a real single-node Slurm.
#
# Brings up munged, slurmctld and slurmd on this machine (Debian's slurm-wlm
# and munge, installed with apt-get when missing), writes a study of 4 shards
# of a small homogeneous scenario with `shearzone slurm` into a folder whose
# path has a space, submits it with its submit.sh, waits for the array and
# the merge to leave squeue, and compares the merged result with one
# `shearzone run` of the same scenario: counts.npy, batch_counts.npy,
# exits.npy, exit_histogram.npy and ensemble.bin byte for byte, summary.json
# up to its timing and backend fields.
#
# The daemons are started in the foreground, in the background of this
# script, and stopped by their own PIDs when it ends, pass or fail; daemons
# that already run are never touched (the check refuses to start instead).
# Slurm's configuration, spool and logs live in a temporary folder
# (SLURM_CONF points there), so /etc/slurm is not touched; munge uses its
# standard key and socket. Needs root (as on the CI machine: fresh Debian 12).
#
# Binary: $SHEARZONE_BIN, else ${CARGO_TARGET_DIR:-target}/release/shearzone.
# Prints `slurm-check: PASS ...` or `slurm-check: FAIL ...` last; exit 0 or 1.
# About half a minute on the 2-core dev VM once the packages are installed.
set -euo pipefail
cd "$(dirname "$0")/.."
PATH=$PATH:/usr/sbin:/sbin

SHARDS=4
REALIZATIONS=4000
SINFO_TIMEOUT_S=60
JOBS_TIMEOUT_S=600

started=$(date +%s)
work=""
pids=()       # daemons this script started, in start order
names=()
jobs_ids=()   # jobs this script submitted
policy_rc=""  # a policy-rc.d this script created

say() { printf 'slurm-check: %s\n' "$*" >&2; }
fail() {
    say "error: $*"
    exit 1
}

cleanup() {
    local rc=$?
    set +e
    # Jobs still queued (a timeout): cancel them and give their processes a
    # moment to end before the daemons go.
    local t
    if [ "${#jobs_ids[@]}" -gt 0 ] && command -v scancel >/dev/null; then
        scancel "${jobs_ids[@]}" 2>/dev/null
        for ((t = 0; t < 20; t++)); do
            [ -z "$(squeue -h 2>/dev/null)" ] && break
            sleep 0.5
        done
    fi
    # Stop our daemons, newest first, by the PIDs recorded when they started.
    local i pid
    for ((i = ${#pids[@]} - 1; i >= 0; i--)); do
        pid=${pids[$i]}
        kill -0 "$pid" 2>/dev/null || continue
        kill -TERM "$pid" 2>/dev/null
        for ((t = 0; t < 100; t++)); do
            kill -0 "$pid" 2>/dev/null || break
            sleep 0.1
        done
        if kill -0 "$pid" 2>/dev/null; then
            say "${names[$i]} (pid $pid) ignored SIGTERM for 10 s: SIGKILL"
            kill -KILL "$pid" 2>/dev/null
        fi
        wait "$pid" 2>/dev/null
    done
    if [ -n "$policy_rc" ]; then
        rm -f "$policy_rc"
    fi
    local took=$(($(date +%s) - started))
    if [ "$rc" -eq 0 ]; then
        rm -rf "$work"
        echo "slurm-check: PASS ($SHARDS Slurm array tasks + merge == one run, byte for byte; ${took} s)"
    else
        if [ -n "$work" ]; then
            say "kept for inspection: $work"
        fi
        echo "slurm-check: FAIL (exit $rc after ${took} s; see the messages above)"
        rc=1
    fi
    exit "$rc"
}
trap cleanup EXIT
trap 'exit 130' INT
trap 'exit 143' TERM

# The PIDs of processes whose name is $1 (from /proc: no procps needed).
pids_named() {
    local f
    for f in /proc/[0-9]*/comm; do
        [ "$(cat "$f" 2>/dev/null)" = "$1" ] && { f=${f#/proc/}; printf '%s ' "${f%/comm}"; }
    done
    return 0
}

# Running daemons: refuse, and leave them alone.
running() {
    local d p
    for d in slurmctld slurmd munged; do
        p=$(pids_named "$d")
        if [ -n "$p" ]; then
            fail "$d is already running (pid ${p% }); this check starts its own Slurm and \
munge and never touches running ones: run it where none runs, or stop them yourself"
        fi
    done
}

[ "$(id -u)" -eq 0 ] || fail "needs root (it starts munged, slurmctld and slurmd)"
bin=${SHEARZONE_BIN:-${CARGO_TARGET_DIR:-target}/release/shearzone}
[ -x "$bin" ] || fail "no shearzone binary at $bin (cargo build --release, or set SHEARZONE_BIN)"
bin=$(realpath "$bin")
command -v python3 >/dev/null || fail "python3 is needed to compare summary.json"
running

# Packages. Services must not start on install (a systemd machine would start
# munge and slurmd): a policy-rc.d that says no, unless one is there already.
if ! command -v slurmctld >/dev/null || ! command -v slurmd >/dev/null \
    || ! command -v sbatch >/dev/null || ! command -v munged >/dev/null; then
    say "installing slurm-wlm and munge"
    if [ ! -e /usr/sbin/policy-rc.d ]; then
        policy_rc=/usr/sbin/policy-rc.d
        printf '#!/bin/sh\nexit 101\n' >"$policy_rc"
        chmod 755 "$policy_rc"
    fi
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -q >&2
    apt-get install -y -q --no-install-recommends slurm-wlm munge >&2
    # The packages enable their services for the next boot; a machine that
    # rebooted would then run them, and this check would refuse to start.
    if command -v systemctl >/dev/null; then
        systemctl disable --quiet munge.service slurmctld.service slurmd.service 2>/dev/null || true
    fi
    if [ -n "$policy_rc" ]; then
        rm -f "$policy_rc"
        policy_rc=""
    fi
    running
fi

work=$(mktemp -d /tmp/slurm-check.XXXXXX)
chmod 755 "$work"
mkdir -p "$work/spool/ctld" "$work/spool/d" "$work/log"

# munge: a key, then the daemon (as root inside a container: --force).
if [ ! -f /etc/munge/munge.key ]; then
    dd if=/dev/urandom bs=1 count=1024 of=/etc/munge/munge.key status=none
fi
chown munge:munge /etc/munge/munge.key
chmod 400 /etc/munge/munge.key
mkdir -p /run/munge
chown munge:munge /run/munge
munged --foreground --force >"$work/log/munged.out" 2>&1 &
pids+=($!)
names+=(munged)
for ((t = 0; ; t++)); do
    if munge -n 2>/dev/null | unmunge >/dev/null 2>&1; then break; fi
    kill -0 "${pids[-1]}" 2>/dev/null || fail "munged exited: $(tail -n 5 "$work/log/munged.out")"
    [ "$t" -lt 100 ] || fail "munged did not answer within 10 s"
    sleep 0.1
done

# Slurm: one node, this machine, all its cores; the configuration from the
# recipe in the shared docs, with every path inside $work.
host=$(uname -n)
host=${host%%.*}
cpus=$(nproc)
mem=$(awk '/^MemTotal:/ { m = int($2 / 1024) - 1024; print (m > 512 ? m : 512) }' /proc/meminfo)
export SLURM_CONF="$work/slurm.conf"
cat >"$SLURM_CONF" <<EOF
ClusterName=shearzone-check
SlurmctldHost=$host(127.0.0.1)
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
StateSaveLocation=$work/spool/ctld
SlurmdSpoolDir=$work/spool/d
SlurmctldPidFile=$work/slurmctld.pid
SlurmdPidFile=$work/slurmd.pid
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
ReturnToService=2
MailProg=/bin/true
SlurmctldLogFile=$work/log/slurmctld.log
SlurmdLogFile=$work/log/slurmd.log
NodeName=$host NodeAddr=127.0.0.1 CPUs=$cpus RealMemory=$mem State=UNKNOWN
PartitionName=debug Nodes=$host Default=YES MaxTime=INFINITE State=UP
EOF
slurmctld -D -i -f "$SLURM_CONF" >"$work/log/slurmctld.out" 2>&1 &
pids+=($!)
names+=(slurmctld)
slurmd -D -N "$host" -f "$SLURM_CONF" >"$work/log/slurmd.out" 2>&1 &
pids+=($!)
names+=(slurmd)

say "waiting for the node to be idle (at most $SINFO_TIMEOUT_S s)"
for ((t = 0; ; t++)); do
    state=$(sinfo -h -N -o '%T' 2>/dev/null | head -n 1 || true)
    [ "$state" = idle ] && break
    for i in 1 2; do
        kill -0 "${pids[$i]}" 2>/dev/null \
            || fail "${names[$i]} exited: $(tail -n 5 "$work/log/${names[$i]}.log" "$work/log/${names[$i]}.out" 2>/dev/null)"
    done
    [ "$t" -lt $((SINFO_TIMEOUT_S * 2)) ] \
        || fail "the node is '${state:-not reported}', not idle, after $SINFO_TIMEOUT_S s: $(tail -n 5 "$work/log/slurmctld.log")"
    sleep 0.5
done

# The study: a path with a space, so the scripts' quoting is tested by the
# real sbatch, bash and slurmd.
study="$work/study dir/homogeneous"
"$bin" slurm --preset homogeneous --realizations "$REALIZATIONS" --shards "$SHARDS" \
    --backend cpu --cpus-per-task 1 --time 00:10:00 --partition debug --out "$study" >&2
submitted=$("$study/submit.sh")
echo "$submitted" >&2
array=$(sed -n 's/^shard array job: \([0-9][0-9]*\).*/\1/p' <<<"$submitted")
merge=$(sed -n 's/^merge job: \([0-9][0-9]*\).*/\1/p' <<<"$submitted")
[ -n "$array" ] && [ -n "$merge" ] || fail "submit.sh printed no job ids"
jobs_ids=("$array" "$merge")

say "waiting for jobs $array (array) and $merge (merge) to leave squeue (at most $JOBS_TIMEOUT_S s)"
for ((t = 0; ; t++)); do
    left=$(squeue -h -o '%i %T' | grep -E "^(${array}_|${array} |${merge} )" || true)
    [ -z "$left" ] && break
    [ "$t" -lt $((JOBS_TIMEOUT_S * 2)) ] || fail "still queued after $JOBS_TIMEOUT_S s: $left"
    sleep 0.5
done
jobs_ids=()

show_logs() {
    local f
    for f in "$study"/logs/*; do
        [ -f "$f" ] || continue
        say "--- ${f#"$study"/} (last lines)"
        tail -n 8 "$f" >&2
    done
}
for ((i = 0; i < SHARDS; i++)); do
    [ -f "$study/shards/shard-$i/counts.npy" ] || { show_logs; fail "shard $i wrote no result"; }
done
[ -f "$study/result/counts.npy" ] || { show_logs; fail "the merge job wrote no result (was it cancelled?)"; }

say "one run of the same scenario, for comparison"
"$bin" run "$study/scenario.toml" --backend cpu --quiet --out "$work/single" >&2

for f in counts.npy batch_counts.npy exits.npy exit_histogram.npy ensemble.bin; do
    cmp "$study/result/$f" "$work/single/$f" >&2 || fail "$f of the merged result differs from one run's"
done
python3 - "$study/result/summary.json" "$work/single/summary.json" <<'EOF' || fail "summary.json differs"
import json, sys
skip = {"elapsed_s", "realizations_per_s", "backend", "backend_detail", "backend_info", "threads", "lattice_draws_built", "thread_budget"}
a, b = (json.load(open(p)) for p in sys.argv[1:3])
da = {k: v for k, v in a.items() if k not in skip}
db = {k: v for k, v in b.items() if k not in skip}
if da != db:
    for k in sorted(set(da) | set(db)):
        if da.get(k) != db.get(k):
            print(f"summary.json field {k!r}: merged {da.get(k)!r} != single {db.get(k)!r}", file=sys.stderr)
    sys.exit(1)
EOF
say "merged result of $SHARDS tasks == one run ($REALIZATIONS realizations)"
