#!/usr/bin/env bash
# Builds the image `genepi:local` without pulling anything: no registry, no base image. The image is
# `FROM scratch` holding the release binary, exactly the shared objects it links (as `ldd` lists them,
# with the dynamic loader), CA certificates, a font for plots, and /etc/passwd and /etc/group naming
# the unprivileged user 10001 whose home and working directory is /data.
#
#   deploy/build-image.sh                       # builds target/release/genepi first if it is missing
#   deploy/build-image.sh --binary PATH --tag NAME:TAG
#   deploy/build-image.sh --print-dockerfile    # prints the Dockerfile it builds from, builds nothing
#
# The image behaves like the one deploy/Dockerfile makes on machines with a registry: the same
# entrypoint (/usr/local/bin/genepi), user (10001), working directory (/data), environment and default
# command (`genepi train` into /data/run). Prints the image's size and the seconds the build took.
set -euo pipefail
cd "$(dirname "$0")/.."

binary=target/release/genepi
tag=genepi:local

# The image's Dockerfile: the root file system, then the runtime lines (user, working directory,
# environment, health check, entrypoint, command) of deploy/Dockerfile's last stage from its USER line
# on, so that both images run the same way from one copy of those lines.
dockerfile() {
  printf 'FROM scratch\nCOPY rootfs/ /\nCOPY --chown=10001:10001 data /data\n'
  awk '/^FROM /{on=0; lines=""} /^USER /{on=1} on{lines=lines $0 "\n"} END{printf "%s", lines}' deploy/Dockerfile
}
while [ $# -gt 0 ]; do
  case "$1" in
    --binary) binary="$2"; shift 2 ;;
    --tag) tag="$2"; shift 2 ;;
    --print-dockerfile) dockerfile; exit 0 ;;
    -h|--help) sed -n '2,13p' "$0"; exit 0 ;;
    *) echo "build-image.sh: unknown argument $1 (--binary PATH, --tag NAME:TAG, --print-dockerfile)" >&2; exit 2 ;;
  esac
done

command -v docker >/dev/null || { echo "build-image.sh: docker is not installed" >&2; exit 1; }
start=$(date +%s.%N)
if [ ! -x "$binary" ]; then
  [ "$binary" = target/release/genepi ] || { echo "build-image.sh: --binary $binary is not an executable file" >&2; exit 1; }
  cargo build --release --locked --bin genepi
fi

ctx=$(mktemp -d)
trap 'rm -rf "$ctx"' EXIT
root="$ctx/rootfs"
mkdir -p "$root/usr/local/bin" "$root/etc/ssl/certs" "$root/tmp" "$ctx/data"
cp "$binary" "$root/usr/local/bin/genepi"
strip "$root/usr/local/bin/genepi" 2>/dev/null || true

# Every shared object the binary links, at the path the loader looks for it, plus the loader itself.
# `ldd` prints "name => /path (addr)" for libraries and "/path (addr)" for the loader.
libs=$(ldd "$binary" | awk '/=>/ { if ($3 ~ /^\//) print $3; next } $1 ~ /^\// { print $1 }')
if ldd "$binary" | grep -q "not found"; then
  echo "build-image.sh: $binary links a library this machine lacks:" >&2
  ldd "$binary" | grep "not found" >&2
  exit 1
fi
for lib in $libs; do
  mkdir -p "$root$(dirname "$lib")"
  cp -L "$lib" "$root$lib"
done

ca=/etc/ssl/certs/ca-certificates.crt
[ -f "$ca" ] && cp "$ca" "$root/etc/ssl/certs/ca-certificates.crt"
for font in /usr/share/fonts/truetype/dejavu/DejaVuSans.ttf /usr/share/fonts/dejavu/DejaVuSans.ttf; do
  if [ -f "$font" ]; then
    mkdir -p "$root/usr/share/fonts/truetype/dejavu"
    cp "$font" "$root/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf"
    break
  fi
done
printf 'root:x:0:0:root:/root:/usr/sbin/nologin\ngenepi:x:10001:10001:genepi:/data:/usr/sbin/nologin\n' >"$root/etc/passwd"
printf 'root:x:0:\ngenepi:x:10001:\n' >"$root/etc/group"
chmod 1777 "$root/tmp"

dockerfile >"$ctx/Dockerfile"

DOCKER_BUILDKIT=0 docker build --quiet -t "$tag" "$ctx" >/dev/null 2>"$ctx/build.err" || {
  cat "$ctx/build.err" >&2
  exit 1
}
end=$(date +%s.%N)
size=$(docker image inspect "$tag" --format '{{.Size}}')
awk -v t="$tag" -v s="$size" -v a="$start" -v b="$end" 'BEGIN {
  printf "built %s: %.1f MiB in %.1f s\n", t, s / 1048576, b - a }'
