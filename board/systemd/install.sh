#!/usr/bin/env bash
# install.sh: the box's installation layout (for a board image or a package).
#
#   board/systemd/install.sh BUILD_BIN_DIR DESTDIR
#
#   DESTDIR/usr/bin/hullcapd                      the appliance program
#   DESTDIR/usr/bin/hullcap                       host tools (optional on a box)
#   DESTDIR/lib/systemd/system/hullcapd.service   the unit (Type=notify, watchdog)
#   DESTDIR/etc/systemd/network/80-hullcap-can.network   can0 at 500 kbit/s
#   DESTDIR/etc/hullcap/hullcapd.conf             site settings ('key = value'), read at start
#   DESTDIR/etc/hullcap/hullcapd.env              HULLCAPD_ARGS for the unit
#   DESTDIR/etc/hullcap/rig.rig                   the box's calibration (hullcap calibrate writes it)
#   DESTDIR/var/lib/hullcap/                      configuration store: two slots written by the
#                                                 console's `save` (atomic, generation + CRC)
#   DESTDIR/usr/share/doc/hullcap/                commissioning guide, CAN protocol, DBC
# The service runs as user hullcap (groups video, dialout); create it with
#   useradd --system --home /var/lib/hullcap --groups video,dialout hullcap
set -euo pipefail
src=$(cd "$(dirname "$0")/../.." && pwd)
bin=${1:?BUILD_BIN_DIR}; dest=${2:?DESTDIR}
install -D -m 0755 "$bin/hullcapd" "$dest/usr/bin/hullcapd"
[[ -x "$bin/hullcap" ]] && install -D -m 0755 "$bin/hullcap" "$dest/usr/bin/hullcap"
install -D -m 0644 "$src/board/systemd/hullcapd.service" "$dest/lib/systemd/system/hullcapd.service"
install -D -m 0644 "$src/board/systemd/hullcap-can.network" "$dest/etc/systemd/network/80-hullcap-can.network"
install -d -m 0755 "$dest/etc/hullcap"
[[ -e "$dest/etc/hullcap/hullcapd.conf" ]] || install -m 0644 "$src/board/systemd/hullcapd.conf" "$dest/etc/hullcap/hullcapd.conf"
[[ -e "$dest/etc/hullcap/hullcapd.env" ]] || printf '# extra hullcapd options for the unit\nHULLCAPD_ARGS=\n' > "$dest/etc/hullcap/hullcapd.env"
[[ -e "$dest/etc/hullcap/rig.rig" ]] || install -m 0644 "$src/data/rigs/paper-5cam.rig" "$dest/etc/hullcap/rig.rig"
install -d -m 0750 "$dest/var/lib/hullcap"
install -d -m 0755 "$dest/usr/share/doc/hullcap"
for doc in docs/commissioning.md docs/can-protocol.md data/can/hullcap.dbc; do
  [[ -f "$src/$doc" ]] && install -m 0644 "$src/$doc" "$dest/usr/share/doc/hullcap/"
done
echo "installed into $dest"
