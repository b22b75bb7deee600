#!/usr/bin/env bash
# Build forksense's container images without any image registry, from Debian's packages and PyPI only:
#   forksense-base:bookworm   a Debian 12 root made with debootstrap (python3.11, libgomp1), `docker import`ed
#   forksense-wheels:<lock>   the edge wheelhouse (deploy/docker/requirements-edge.txt, hash-checked), a
#                             files-only image the edge build copies the wheels from (never into the result)
#   forksense:edge            every service of every unit on a CPU (deploy/docker/Dockerfile); no PyTorch
# Each step is skipped when its result is there already: the base root and the wheelhouse are kept under
# FORKSENSE_BUILD_CACHE, the Dockerfile installs the dependencies before it copies the code, so a rebuild
# after a code change only re-copies the code (and recompiles the numba kernels).
#
# Usage: deploy/images.sh [build]   base + wheels + edge image, then each image's size
#        deploy/images.sh lock      re-resolve requirements-edge.txt from pyproject.toml (needs PyPI)
#        deploy/images.sh gpu       also build forksense:gpu (deploy/docker/Dockerfile.gpu; needs the
#                                   nvidia/cuda base image in the local image store)
# Env: FORKSENSE_BUILD_CACHE (default /var/cache/forksense-build), DEBIAN_MIRROR (default
#      http://deb.debian.org/debian), PYTHON (host Python 3.11 with pip, default python3), FORKSENSE_REBUILD_BASE=1.
# Needs: root (debootstrap), docker, debootstrap, a host Python with pip. Long steps run under nice.
set -euo pipefail
shopt -s inherit_errexit  # a failing step inside $(...) stops the build too

repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cache="${FORKSENSE_BUILD_CACHE:-/var/cache/forksense-build}"
mirror="${DEBIAN_MIRROR:-http://deb.debian.org/debian}"
python="${PYTHON:-python3}"
suite=bookworm
base_tag="forksense-base:$suite"
lock="$repo/deploy/docker/requirements-edge.txt"
# The base system: the interpreter of the pinned wheels (cp311), OpenMP of onnxruntime/embree, TLS roots,
# iproute2 for `ip link show can0` on a truck. python3-distutils provides python3.11-distutils, which
# python3.11-venv needs and debootstrap does not resolve through a virtual package by itself.
# libgl1: ouster-sdk's compiled bindings link it.
base_packages=python3.11,python3.11-venv,python3-distutils,libgomp1,ca-certificates,iproute2,libgl1
gl_drivers="libglx-mesa0 libgl1-mesa-dri libllvm15 libz3-4 libglapi-mesa libsensors5 libsensors-config"
gl_drivers+=" libdrm-amdgpu1 libdrm-intel1 libdrm-nouveau2 libdrm-radeon1 libpciaccess0"
export SOURCE_DATE_EPOCH="${SOURCE_DATE_EPOCH:-$(git -C "$repo" log -1 --format=%ct 2>/dev/null || date +%s)}"

log() { printf '[images.sh %(%H:%M:%S)T] %s\n' -1 "$*" >&2; }
have_image() { docker image inspect "$1" >/dev/null 2>&1; }
lock_id() { sha256sum "$lock" | cut -c1-12; }

make_base_tar() {
  local root="$cache/rootfs-$suite" tar="$cache/base-$suite.tar"
  command -v debootstrap >/dev/null || { echo "images.sh: debootstrap not found (apt-get install debootstrap)" >&2; exit 2; }
  rm -rf "$root" && mkdir -p "$cache"
  log "debootstrap $suite ($base_packages) from $mirror"
  nice -n 10 debootstrap --variant=minbase --include="$base_packages" "$suite" "$root" "$mirror" \
    >"$cache/debootstrap.log" 2>&1 || { tail -20 "$cache/debootstrap.log" >&2; exit 1; }
  # ouster-sdk's bindings link libGL (for its viewer); no service draws, so the GL dispatch libraries stay
  # and the Mesa drivers a GL context would load (LLVM among them, ~165 MB) go.
  local mesa
  mesa="$(chroot "$root" dpkg-query -W -f '${Package}\n' $gl_drivers 2>/dev/null || true)"
  [ -z "$mesa" ] || chroot "$root" dpkg --purge --force-depends $mesa >>"$cache/debootstrap.log" 2>&1
  # What an image does not need: package lists and caches, logs, docs, man pages, locales but C.
  rm -rf "$root"/var/lib/apt/lists/* "$root"/var/cache/apt/* "$root"/var/log/* "$root"/tmp/* \
    "$root"/usr/share/doc/* "$root"/usr/share/man/* "$root"/usr/share/info/*
  find "$root/usr/share/locale" -mindepth 1 -maxdepth 1 ! -name 'locale.alias' -exec rm -rf {} +
  chroot "$root" dpkg-query -W -f '${Package}=${Version}\n' >"$cache/base-$suite.packages"
  # Fixed order, owners and times: the same packages give the same tar.
  tar --sort=name --numeric-owner --mtime="@$SOURCE_DATE_EPOCH" --clamp-mtime -C "$root" -cf "$tar.tmp" .
  mv "$tar.tmp" "$tar" && rm -rf "$root"
}

build_base() {
  local tar="$cache/base-$suite.tar"
  if [ "${FORKSENSE_REBUILD_BASE:-0}" = 1 ]; then rm -f "$tar"; docker image rm -f "$base_tag" >/dev/null 2>&1 || true; fi
  have_image "$base_tag" && { log "$base_tag: present"; return; }
  [ -f "$tar" ] || make_base_tar
  log "docker import $base_tag ($(wc -l <"$cache/base-$suite.packages") packages)"
  docker import --change 'ENV LANG=C.UTF-8 PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
    --change 'CMD ["/bin/bash"]' --message "debootstrap $suite minbase + $base_packages" "$tar" "$base_tag" >/dev/null
}

build_wheels() {
  local tag dir platforms=()
  tag="forksense-wheels:$(lock_id)" dir="$cache/wheels-$(lock_id)"
  # Every glibc the base's 2.36 runs: pip matches --platform tags as given, without the older ones.
  for v in $(seq 36 -1 5); do platforms+=(--platform "manylinux_2_${v}_x86_64"); done
  platforms+=(--platform manylinux2014_x86_64 --platform manylinux2010_x86_64 --platform manylinux1_x86_64)
  have_image "$tag" && { log "$tag: present"; echo "$tag"; return; }
  if [ ! -d "$dir" ]; then
    log "wheelhouse for cp311 manylinux x86_64 from $lock"
    rm -rf "$dir.tmp" && mkdir -p "$dir.tmp"
    # Files an earlier lock's wheelhouse has are taken from there (still hash-checked), not fetched again.
    local previous links=()
    for previous in "$cache"/wheels-*; do
      [ -d "$previous" ] && [ "${previous%.tmp}" = "$previous" ] && links+=(--find-links "$previous")
    done
    # --require-hashes: every file must be the one the lock names. --no-deps: the lock is the closure.
    nice -n 10 "$python" -m pip download --quiet --dest "$dir.tmp" --no-deps --require-hashes \
      --only-binary=:all: --python-version 3.11 --implementation cp --abi cp311 \
      "${platforms[@]}" "${links[@]}" -r "$lock"
    mv "$dir.tmp" "$dir"
  fi
  log "files-only image $tag ($(du -sh "$dir" | cut -f1))"
  printf 'FROM scratch\nCOPY . /wheels/\n' | docker build --quiet --force-rm -t "$tag" -f - "$dir" >/dev/null
  echo "$tag"
}

build_edge() {
  local wheels="$1"
  log "forksense:edge from $repo (deploy/docker/Dockerfile)"
  nice -n 10 docker build --quiet --force-rm -f "$repo/deploy/docker/Dockerfile" \
    --build-arg "BASE=$base_tag" --build-arg "WHEELS=$wheels" -t forksense:edge "$repo" >/dev/null
}

build_gpu() {
  local wheels="$1"
  log "forksense:gpu from $repo (deploy/docker/Dockerfile.gpu)"
  nice -n 10 docker build --quiet --force-rm -f "$repo/deploy/docker/Dockerfile.gpu" --build-arg "WHEELS=$wheels" \
    -t forksense:gpu "$repo" >/dev/null
}

relock() {
  # The closure of the edge dependencies (pyproject's [project].dependencies, never the train extra) plus
  # what builds the project's metadata, resolved for this interpreter, one hash per file.
  local report
  report="$(mktemp)"
  "$python" - "$repo/pyproject.toml" >"$report.in" <<'EOF'
import sys, tomllib
p = tomllib.load(open(sys.argv[1], "rb"))
print("\n".join(p["project"]["dependencies"] + p["build-system"]["requires"]))
EOF
  "$python" -m pip install --quiet --dry-run --ignore-installed --only-binary=:all: --report "$report" -r "$report.in"
  "$python" - "$report" >"$lock" <<'EOF'
import json, sys
rows = sorted(
    (i["metadata"]["name"].lower(), i["metadata"]["version"], i["download_info"]["archive_info"]["hashes"]["sha256"])
    for i in json.load(open(sys.argv[1]))["install"]
)
print("# The edge image's Python packages: the closure of pyproject.toml's dependencies and build-system")
print("# requires, for CPython 3.11 on manylinux x86_64. Made by `deploy/images.sh lock`; do not edit by hand.")
for name, version, sha in rows:
    print(f"{name}=={version} --hash=sha256:{sha}")
EOF
  rm -f "$report" "$report.in"
  if grep -qiE '^(torch|torchvision)==' "$lock"; then echo "images.sh: PyTorch in the edge lock" >&2; exit 1; fi
  log "$lock: $(grep -c '==' "$lock") packages"
}

sizes() {
  for image in "$@"; do
    have_image "$image" || continue
    docker image inspect -f '{{.Size}}' "$image" |
      awk -v i="$image" '{ printf "image %-28s %7.1f MB\n", i, $1 / 1e6 }'
  done
}

main() {
  local what="${1:-build}" t0 wheels
  t0=$(date +%s)
  case "$what" in
    lock) relock; return ;;
    build | gpu) ;;
    *) echo "usage: deploy/images.sh [build|gpu|lock]" >&2; exit 2 ;;
  esac
  command -v docker >/dev/null || { echo "images.sh: docker not found" >&2; exit 2; }
  build_base
  wheels="$(build_wheels)"
  build_edge "$wheels"
  [ "$what" = gpu ] && build_gpu "$wheels"
  sizes "$base_tag" "$wheels" forksense:edge forksense:gpu
  log "done in $(($(date +%s) - t0)) s (load $(cut -d' ' -f1-3 /proc/loadavg))"
}

main "$@"
