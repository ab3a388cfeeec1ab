#!/usr/bin/env bash
# Build the local base image (default fluidswarm-base:bookworm-v2) from Debian's own
# packages with debootstrap, for hosts without an image registry: nothing is pulled.
# It holds python3 (3.11 on bookworm) with venv, and iptables for the impairment override
# (docker/compose.impair.yaml: packet drop inside a robot container's own network
# namespace); docker/Dockerfile installs the project on top of it from wheels. Does
# nothing if the image exists already (v2: iptables added; bump the tag when the
# package list changes, so an old base is not reused). Needs root.
#   usage: docker/build-base.sh [IMAGE]     (env MIRROR overrides the Debian mirror)
set -euo pipefail
image=${1:-fluidswarm-base:bookworm-v2}

if docker image inspect "$image" >/dev/null 2>&1; then
	echo "build-base: $image exists"
	exit 0
fi

# The host's own Debian mirror (deb822 .sources or a one-line sources.list).
mirror=${MIRROR:-$(
	{
		grep -hs '^URIs:' /etc/apt/sources.list.d/*.sources || true
		grep -hs '^deb ' /etc/apt/sources.list /etc/apt/sources.list.d/*.list || true
	} | awk '$2 !~ /security/ && $2 ~ /^https?:/ {print $2; exit}'
)}
mirror=${mirror:-http://deb.debian.org/debian}

root=$(mktemp -d /tmp/fluidswarm-base.XXXXXX)
trap 'rm -rf "$root"' EXIT
echo "build-base: debootstrap bookworm from $mirror into $root"
debootstrap --variant=minbase --include=python3,python3-venv,ca-certificates,iptables \
	bookworm "$root" "$mirror" >"$root.log" 2>&1 ||
	{ tail -n 20 "$root.log"; rm -f "$root.log"; exit 1; }
rm -f "$root.log"
# Smaller image: no package lists or caches in the base.
rm -rf "$root"/var/cache/apt/archives/*.deb "$root"/var/lib/apt/lists/*
tar -C "$root" -c . | docker import \
	--change 'ENV LANG=C.UTF-8' --change 'CMD ["/bin/bash"]' - "$image" >/dev/null
echo "build-base: $image built"
