#!/bin/bash
# local-cluster.sh N [DIR] - a coordinator and N workers on this machine,
# for trying the service or testing it: build/radbake-server on 127.0.0.1
# (no token: loopback only) with its database in DIR (default: a fresh
# temporary directory), and N build/radbake-worker processes. Prints the
# pids and how to submit; Ctrl-C (or any exit) stops them all.
#
#   make && deploy/local-cluster.sh 3
#   RADBAKE_SERVER=127.0.0.1:7733 build/radbake submit scenes/cornell/CornellBox-Original.obj --wait
#
# Environment: BIN (default build), PORT (default 7733), THREADS (per
# worker, default 0 = all cores), SERVER_ARGS (extra server flags).
set -euo pipefail

usage() {
    echo "usage: $0 N [DIR]   (N workers, 1..64; DIR holds radbake.db)" >&2
    exit 2
}

[ $# -ge 1 ] && [ $# -le 2 ] || usage
n=$1
case $n in ''|*[!0-9]*) usage ;; esac
[ "$n" -ge 1 ] && [ "$n" -le 64 ] || usage

bin=${BIN:-build}
port=${PORT:-7733}
threads=${THREADS:-0}
for b in radbake-server radbake-worker; do
    if [ ! -x "$bin/$b" ]; then
        echo "$0: $bin/$b not found: run make first (or set BIN)" >&2
        exit 1
    fi
done

if [ $# -eq 2 ]; then
    dir=$2
    mkdir -p "$dir"
    own_dir=0
else
    dir=$(mktemp -d "${TMPDIR:-/tmp}/radbake-cluster.XXXXXX")
    own_dir=1
fi

pids=""
stop() {
    trap - EXIT INT TERM
    if [ -n "$pids" ]; then
        echo "stopping: $pids"
        # workers and server get SIGTERM (a clean stop); wait for each
        for p in $pids; do kill -TERM "$p" 2>/dev/null || true; done
        for p in $pids; do wait "$p" 2>/dev/null || true; done
    fi
    if [ "$own_dir" = 1 ]; then
        rm -rf "$dir"
    fi
}
trap stop EXIT
trap 'exit 130' INT
trap 'exit 143' TERM

addr=127.0.0.1:$port
# shellcheck disable=SC2086
"$bin/radbake-server" --listen "$addr" --db "$dir/radbake.db" ${SERVER_ARGS:-} &
server_pid=$!
pids=$server_pid
echo "radbake-server   pid $server_pid  listening on $addr  db $dir/radbake.db"

# wait (at most 10 s) until it accepts connections
i=0
until (exec 3<>"/dev/tcp/127.0.0.1/$port") 2>/dev/null; do
    if ! kill -0 "$server_pid" 2>/dev/null; then
        echo "$0: radbake-server exited" >&2
        exit 1
    fi
    i=$((i + 1))
    if [ $i -gt 100 ]; then
        echo "$0: radbake-server does not listen on $addr" >&2
        exit 1
    fi
    sleep 0.1
done

k=1
while [ $k -le "$n" ]; do
    "$bin/radbake-worker" --server "$addr" --name "local-$k" --threads "$threads" --quiet &
    echo "radbake-worker   pid $!  name local-$k"
    pids="$pids $!"
    k=$((k + 1))
done

cat <<MSG

submit a bake:   RADBAKE_SERVER=$addr $bin/radbake submit scenes/cornell/CornellBox-Original.obj --wait
see the workers: RADBAKE_SERVER=$addr $bin/radbake workers
Ctrl-C stops the server and the workers.
MSG

# until Ctrl-C, or until the server exits
wait "$server_pid" || true
