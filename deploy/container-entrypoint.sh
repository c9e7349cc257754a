#!/bin/sh
# The container's entrypoint (deploy/Containerfile): "server [FLAGS]" or
# "worker [FLAGS]"; anything else runs as a command.
set -eu
role=${1:-worker}
[ $# -gt 0 ] && shift
case $role in
server)
    # Listening beyond loopback needs the token (the server refuses
    # tokenless non-loopback peers).
    exec /usr/local/bin/radbake-server --listen "${RADBAKE_LISTEN:-0.0.0.0:7733}" \
        --db /var/lib/radbake/radbake.db --token-file "${RADBAKE_TOKEN_FILE:-/etc/radbake/token}" "$@"
    ;;
worker)
    # RADBAKE_SERVER and RADBAKE_TOKEN_FILE come from the environment
    exec /usr/local/bin/radbake-worker "$@"
    ;;
*)
    exec "$role" "$@"
    ;;
esac
