#!/usr/bin/env bash
# fetch-kernel.sh: get Debian's own kernel for the emulated board, without
# installing it on the host (apt-get download + dpkg -x into a cache folder).
#
#   board/qemu/fetch-kernel.sh            prints the folder holding the
#                                          unpacked kernel (on stdout, last line)
#
# Cache: ${HULLCAP_BOARD_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/hullcap/emulated-board}/
#        <kernel package>_<version>/   (.deb, unpacked tree, .complete stamp)
# The kernel package moves with Debian's security updates; a new version gets
# a new folder, an old one is reused by every later run and by a fresh clone.
set -euo pipefail

cache_root=${HULLCAP_BOARD_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/hullcap/emulated-board}

# linux-image-amd64 is the meta package; it depends on the versioned image.
kernel_pkg=$(apt-cache depends linux-image-amd64 2>/dev/null |
             awk '/Depends: linux-image-[0-9]/{print $2; exit}')
if [[ -z "$kernel_pkg" ]]; then
  echo "fetch-kernel: apt-cache knows no linux-image-amd64 (run apt-get update?)" >&2
  exit 3
fi
kernel_ver=$(apt-cache show --no-all-versions "$kernel_pkg" 2>/dev/null |
             awk '/^Version:/{print $2; exit}')
if [[ -z "$kernel_ver" ]]; then
  echo "fetch-kernel: no version for $kernel_pkg in apt's lists" >&2
  exit 3
fi

dir="$cache_root/${kernel_pkg}_${kernel_ver}"
if [[ ! -f "$dir/.complete" ]]; then
  echo "fetch-kernel: downloading $kernel_pkg $kernel_ver into $dir" >&2
  rm -rf "$dir.partial"
  mkdir -p "$dir.partial/deb"
  # apt-get download writes into the current folder; it needs no root.
  (cd "$dir.partial/deb" && apt-get download -q "$kernel_pkg=$kernel_ver" >&2)
  dpkg -x "$dir.partial/deb/"*.deb "$dir.partial/root"
  # The unpacked tree and the .deb are what later runs reuse.
  kver=${kernel_pkg#linux-image-}
  [[ -f "$dir.partial/root/boot/vmlinuz-$kver" ]] || {
    echo "fetch-kernel: $kernel_pkg has no /boot/vmlinuz-$kver" >&2; exit 3; }
  echo "$kver" > "$dir.partial/kernel-release"
  touch "$dir.partial/.complete"
  rm -rf "$dir"
  mv "$dir.partial" "$dir"
else
  echo "fetch-kernel: cached $kernel_pkg $kernel_ver in $dir" >&2
fi
echo "$dir"
