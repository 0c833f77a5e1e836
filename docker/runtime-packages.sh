#!/usr/bin/env bash
# Prints the Debian packages that provide the shared libraries the given binaries load
# directly (their ELF NEEDED entries, resolved with ldd, mapped to packages with dpkg -S).
# apt pulls in the rest as dependencies. This is how the runtime package list in
# docker/Dockerfile was derived:
#   docker/runtime-packages.sh build/bin/vlma-server build/bin/vlma build/bin/vlma-sim
# Packages every Debian image already has (libc6, libgcc-s1, libstdc++6) are left out.
set -euo pipefail
if [ $# -eq 0 ]; then
  echo "usage: $0 BINARY..." >&2
  exit 2
fi
for bin in "$@"; do
  [ -x "$bin" ] || { echo "$0: $bin is not an executable" >&2; exit 2; }
  needed=$(readelf -d "$bin" | sed -n 's/.*(NEEDED).*\[\(.*\)\]/\1/p')
  for lib in $needed; do
    path=$(ldd "$bin" | awk -v l="$lib" '$1 == l { print $3 }')
    if [ -z "$path" ] || [ "$path" = "not" ]; then
      echo "$0: $bin needs $lib, which ldd cannot resolve" >&2
      exit 1
    fi
    # dpkg knows the path under /usr/lib or /lib (usr-merge): try both spellings.
    real=$(readlink -f "$path")
    pkg=$(dpkg -S "$path" 2>/dev/null || dpkg -S "$real" 2>/dev/null || dpkg -S "${real#/usr}" 2>/dev/null \
          || dpkg -S "/usr$real" 2>/dev/null || true)
    if [ -z "$pkg" ]; then
      echo "$0: no Debian package owns $path ($lib, needed by $bin)" >&2
      exit 1
    fi
    echo "${pkg%%:*}"
  done
done | sed 's/:amd64$//; s/:arm64$//' | grep -vxE 'libc6|libgcc-s1|libstdc\+\+6' | sort -u
