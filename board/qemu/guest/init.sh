#!/bin/sh
# /init of the emulated board (busybox initramfs, board/qemu/build-initramfs.sh).
# Mounts the kernel file systems and the host's exchange folder (9p, tag
# "hullcap"), runs /hullcap/tests.sh with the settings the host put on the
# kernel command line (they arrive here as environment variables), then
# powers off. Everything the host parses is a "HULLCAP-" marker line.
export PATH=/usr/bin:/usr/sbin:/bin:/sbin
mount -t proc proc /proc
mount -t sysfs sysfs /sys
mount -t devtmpfs devtmpfs /dev 2>/dev/null
mkdir -p /dev/pts /dev/shm
mount -t devpts devpts /dev/pts
mount -t tmpfs tmpfs /tmp
mount -t tmpfs tmpfs /run
echo 1 > /proc/sys/kernel/printk_ratelimit 2>/dev/null
# Keep the kernel's own messages off the console the host parses (warnings
# stay in dmesg, which the tests copy out).
echo "1 4 1 7" > /proc/sys/kernel/printk
hostname hullcap-board

echo "HULLCAP-BOOT kernel=$(uname -r) uptime=$(cut -d' ' -f1 /proc/uptime)s cpus=$(nproc)"
modprobe virtio_pci 2>/dev/null
if modprobe 9pnet_virtio && modprobe 9p &&
   mount -t 9p -o trans=virtio,version=9p2000.L,msize=262144 hullcap /share; then
  :
else
  echo "HULLCAP-TEST share FAIL cannot mount the host's 9p exchange folder"
fi

sh /hullcap/tests.sh
echo "HULLCAP-POWEROFF uptime=$(cut -d' ' -f1 /proc/uptime)s"
sync
umount /share 2>/dev/null
poweroff -f
