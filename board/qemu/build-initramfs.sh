#!/usr/bin/env bash
# build-initramfs.sh: the emulated board's root file system, a minimal busybox
# initramfs packed with `busybox cpio -o -H newc -R 0:0`.
#
#   board/qemu/build-initramfs.sh KERNEL_DIR OUT.cpio PROGRAM...
#
# KERNEL_DIR   the folder fetch-kernel.sh printed (Debian's unpacked kernel)
# PROGRAM...   host programs to carry (hullcapd, can-utils, v4l-utils, ...);
#              each is copied with every library `ldd` lists, at the same
#              path, plus the dynamic loader: a host-built program runs as is.
# It holds: busybox (static), /init (board/qemu/guest/init.sh), the guest test
# script, the kernel modules the tests need with their dependencies (closure
# read from each .ko's .modinfo section) and modules.dep made by busybox depmod.
set -euo pipefail

here=$(cd "$(dirname "$0")" && pwd)
kernel_dir=$1; out=$2; shift 2
kver=$(cat "$kernel_dir/kernel-release")
mods_src="$kernel_dir/root/lib/modules/$kver"
busybox_bin=$(command -v busybox)
[[ -x /bin/busybox ]] && busybox_bin=/bin/busybox
if ! file -L "$busybox_bin" 2>/dev/null | grep -q 'statically linked'; then
  # Debian's busybox-static ships /bin/busybox statically linked.
  echo "build-initramfs: $busybox_bin is not statically linked (install busybox-static)" >&2
  exit 3
fi

stage="$out.d"
rm -rf "$stage"
mkdir -p "$stage"/{bin,sbin,usr/bin,usr/sbin,proc,sys,dev,tmp,run,mnt,share,etc,hullcap,lib/modules/"$kver"}

# busybox and its applets (symlinks; /sbin/ip stays iproute2's, see below).
cp "$busybox_bin" "$stage/bin/busybox"
for applet in $("$busybox_bin" --list); do
  [[ -e "$stage/bin/$applet" ]] || ln -s busybox "$stage/bin/$applet"
done

# Kernel modules: the tests' modules and everything they depend on.
declare -A want_seen=()
module_path() {  # module name -> .ko path under mods_src ('-' and '_' are one)
  local name=${1//-/_} alt=${1//_/-}
  find "$mods_src/kernel" \( -name "$name.ko" -o -name "$alt.ko" \) -print -quit
}
add_module() {
  local name=${1//-/_} ko deps dep
  [[ -n "${want_seen[$name]:-}" ]] && return 0
  want_seen[$name]=1
  ko=$(module_path "$name")
  if [[ -z "$ko" ]]; then
    # Built into this kernel? Then there is nothing to copy.
    grep -q "/${name}.ko\$\|/${name//_/-}.ko\$" "$mods_src/modules.builtin" && return 0
    echo "build-initramfs: module $name not found in $mods_src" >&2; exit 3
  fi
  mkdir -p "$stage/lib/modules/$kver/$(dirname "${ko#$mods_src/}")"
  cp "$ko" "$stage/lib/modules/$kver/${ko#$mods_src/}"
  deps=$(objcopy -O binary --only-section=.modinfo "$ko" /dev/stdout 2>/dev/null |
         tr '\0' '\n' | sed -n 's/^depends=//p' | tr ',' ' ')
  for dep in $deps; do add_module "$dep"; done
}
for m in can can_raw can_dev vcan vivid virtio_pci 9pnet_virtio 9p; do add_module "$m"; done
cp "$mods_src"/modules.builtin "$mods_src"/modules.order "$stage/lib/modules/$kver/"
[[ -f "$mods_src/modules.builtin.modinfo" ]] && cp "$mods_src/modules.builtin.modinfo" "$stage/lib/modules/$kver/"
"$busybox_bin" depmod -b "$stage" "$kver"

# Programs with their shared libraries at the same paths.
copy_with_path() {  # copy file (following links) to the same path in stage
  local src=$1 dst="$stage$1"
  [[ -e "$dst" ]] && return 0
  mkdir -p "$(dirname "$dst")"
  cp -L "$src" "$dst"
}
for prog in "$@"; do
  [[ -x "$prog" ]] || { echo "build-initramfs: no program $prog" >&2; exit 3; }
  case "$prog" in
    /usr/bin/*|/usr/sbin/*|/sbin/*|/bin/*) copy_with_path "$prog" ;;
    *) cp -L "$prog" "$stage/usr/bin/$(basename "$prog")" ;;   # project binaries
  esac
  # "libx.so => /path (0x..)" and the loader "/lib64/ld-linux-x86-64.so.2 (0x..)"
  for lib in $(ldd "$prog" 2>/dev/null | awk '/=> \//{print $3} /^\t\//{print $1}'); do
    copy_with_path "$lib"
  done
done
[[ -e "$stage/lib64/ld-linux-x86-64.so.2" ]] || copy_with_path /lib64/ld-linux-x86-64.so.2

install -m 0755 "$here/guest/init.sh" "$stage/init"
install -m 0755 "$here/guest/tests.sh" "$stage/hullcap/tests.sh"
echo "$kver" > "$stage/hullcap/kernel-release"

(cd "$stage" && find . | LC_ALL=C sort | "$busybox_bin" cpio -o -H newc -R 0:0 2>/dev/null) > "$out"
echo "build-initramfs: $out ($(du -h "$out" | cut -f1), $(find "$stage/lib/modules" -name '*.ko' | wc -l) modules)" >&2
