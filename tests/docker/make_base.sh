#!/usr/bin/env bash
# A Debian bookworm base image made from Debian's packages, for machines that reach Debian's
# archive but no image registry:  tests/docker/make_base.sh [TAG]   (default quadgait-base:bookworm)
# Then: docker build --build-arg BASE=quadgait-base:bookworm .
#
# Needs root, debootstrap and a running Docker engine. The host's locally added CA certificates
# (/usr/local/share/ca-certificates) are copied into the base, so that pip inside the build trusts
# the same TLS endpoints as the host does (where egress passes through a TLS proxy); the
# Dockerfile's ca-certificates install merges them into the system bundle.
set -euo pipefail
tag=${1:-quadgait-base:bookworm}
mirror=${DEBIAN_MIRROR:-http://deb.debian.org/debian}
root=$(mktemp -d /tmp/quadgait-base.XXXXXX)
trap 'rm -rf "$root"' EXIT
debootstrap --variant=minbase bookworm "$root" "$mirror" >"$root.log" 2>&1 || {
  tail -20 "$root.log" >&2; rm -f "$root.log"; exit 1; }
rm -f "$root.log"
if compgen -G "/usr/local/share/ca-certificates/*.crt" >/dev/null; then
  mkdir -p "$root/usr/local/share/ca-certificates"
  cp /usr/local/share/ca-certificates/*.crt "$root/usr/local/share/ca-certificates/"
fi
# an image's apt keeps no package lists and no downloaded packages
rm -rf "$root"/var/lib/apt/lists/* "$root"/var/cache/apt/archives/*.deb
tar -C "$root" -c . | docker import - "$tag" >/dev/null
echo "make_base: $tag ($(docker image inspect -f '{{.Size}}' "$tag") bytes)"
