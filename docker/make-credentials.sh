#!/bin/sh
# Write fresh per-role credentials for an access-controlled router (docs/security.md).
#
#   docker/make-credentials.sh DIR
#
# DIR/users.txt           zenoh usrpwd dictionary (user:password a line) for
#                         `fluidswarm router --users DIR/users.txt --acl RUN`
# DIR/<role>.env          FLUIDSWARM_USER / FLUIDSWARM_PASSWORD for that role's
#                         containers (compose `env_file:`), roles: orchestrator fieldsvc robot,
#                         viewer (`fluidswarm view --connect`, `fluidswarm deploy --view`),
#                         and router (what a linked router presents to the one it links to,
#                         docker/compose.two-routers.yaml; no ACL grants it anything else)
#
# Passwords are 128 random bits from /dev/urandom (hex). Files are mode 0600. An existing
# DIR/users.txt is never overwritten: delete it to rotate (and restart the router, zenoh
# reads the dictionary at start-up).
set -eu

if [ "$#" -ne 1 ]; then
    echo "usage: $0 DIR" >&2
    exit 2
fi
dir=$1
users="$dir/users.txt"
if [ -e "$users" ]; then
    echo "$users exists; delete it first to make new credentials" >&2
    exit 1
fi
mkdir -p "$dir"
umask 077
tmp="$users.tmp.$$"
trap 'rm -f "$tmp"' EXIT
: >"$tmp"
for role in orchestrator fieldsvc robot viewer router; do
    password=$(od -An -N16 -tx1 /dev/urandom | tr -d ' \n')
    printf '%s:%s\n' "$role" "$password" >>"$tmp"
    printf 'FLUIDSWARM_USER=%s\nFLUIDSWARM_PASSWORD=%s\n' "$role" "$password" >"$dir/$role.env"
done
mv "$tmp" "$users"
trap - EXIT
echo "wrote $users and $dir/{orchestrator,fieldsvc,robot,viewer,router}.env"
