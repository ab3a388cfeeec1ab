#!/usr/bin/env bash
# Make this host able to run the fluidswarm containers, idempotently: install Debian's
# docker.io, debootstrap and docker-compose if missing, start dockerd if it is not
# running, and wait until it answers. Needs root (CI runs as root). Nothing is pulled.
set -euo pipefail

need=()
command -v dockerd >/dev/null || need+=(docker.io)
command -v debootstrap >/dev/null || need+=(debootstrap)
command -v docker-compose >/dev/null || docker compose version >/dev/null 2>&1 ||
	need+=(docker-compose)
if ((${#need[@]})); then
	echo "setup-host: installing ${need[*]}"
	export DEBIAN_FRONTEND=noninteractive
	apt-get install -y -q "${need[@]}" >/dev/null ||
		{ apt-get update -q >/dev/null && apt-get install -y -q "${need[@]}" >/dev/null; }
fi

if ! docker info >/dev/null 2>&1; then
	if ! pgrep -x dockerd >/dev/null; then
		echo "setup-host: starting dockerd (log: /tmp/dockerd.log)"
		# Its own session: it outlives this script (and the CI step), as a daemon should.
		setsid dockerd >/tmp/dockerd.log 2>&1 </dev/null &
	fi
	for _ in $(seq 60); do
		docker info >/dev/null 2>&1 && break
		sleep 1
	done
fi
docker info >/dev/null 2>&1 || { echo "setup-host: dockerd did not come up (see /tmp/dockerd.log)"; exit 1; }
echo "setup-host: docker $(docker version --format '{{.Server.Version}}') ready"
