#!/bin/sh
# PID 1 of the vcan guest booted by tools/vcan_guest.py (busybox sh, inside the initramfs).
#
# 1. load CAN, vcan and 9p modules (order in /modules.order, computed by the host from the
#    modules' own "depends=" fields: the kernel package has no usable modules.dep);
# 2. mount the 9p shares: "results" (read-write, per run), "hostroot" (host /, read-only),
#    "repo" (the repository, read-write, at its own host path) and "share0".. (each --share DIR
#    of the host, read-write, at its own host path);
# 3. create vcan0 and bring it up;
# 4. chroot into the host root and run /results/cmd.sh (written by the host) with its output in
#    /results/output, then write its exit code to /results/rc and power off.
# The host reads /results/rc: QEMU itself exits 0 whatever happened here.
# With GUEST_INIT=systemd in guest.conf, step 4 is instead: switch_root into the host root with
# its systemd as PID 1 (see below).

export PATH=/bin
/bin/busybox mkdir -p /proc /sys /dev /results /host /tmp
/bin/busybox --install -s /bin
mount -t proc proc /proc
mount -t sysfs sysfs /sys
mount -t devtmpfs devtmpfs /dev 2>/dev/null
exec </dev/null >/dev/console 2>&1

say() { echo "vcan-guest[$(cut -d' ' -f1 /proc/uptime)s]: $*"; }
results_ok=0
fail() {
    say "SETUP FAILED: $*"
    if [ "$results_ok" = 1 ]; then echo "$*" > /results/setup-error; fi
    sync
    poweroff -f
    reboot -f
}

say "init started"
for m in $(cat /modules.order); do
    insmod "/lib/modules/$m.ko" || fail "insmod $m.ko"
done

P9="trans=virtio,version=9p2000.L,msize=262144"
mount -t 9p -o "$P9,cache=none" results /results || fail "mount 9p share 'results'"
results_ok=1
[ -r /results/guest.conf ] || fail "/results/guest.conf missing"
. /results/guest.conf   # sets REPO (absolute host path of the repository)
# P9_ACCESS=any (systemd mode): one attach for all users, so that a unit's own user (and its
# user namespace) reads the host root and the repository as root does; the kernel still checks
# the files' modes
[ -n "${P9_ACCESS:-}" ] && P9="$P9,access=$P9_ACCESS"

mount -t 9p -o "$P9,ro,cache=$HOST_CACHE" hostroot /host || fail "mount 9p share 'hostroot' (host /, read-only)"
mount -t proc proc /host/proc || fail "mount /proc in the host root"
mount -t sysfs sysfs /host/sys || fail "mount /sys in the host root"
mount -t devtmpfs devtmpfs /host/dev || fail "mount /dev in the host root"
mkdir -p /host/dev/pts /host/dev/shm
mount -t devpts devpts /host/dev/pts
mount -t tmpfs -o mode=1777 tmpfs /host/dev/shm || fail "mount /dev/shm in the host root"
mount -t tmpfs -o mode=0755 tmpfs /host/run || fail "mount tmpfs on /run in the host root"
mkdir -p /host/run/vcan-tmp /host/run/vcan-home
chmod 1777 /host/run/vcan-tmp
mkdir -p "/host$REPO" 2>/dev/null
mount -t 9p -o "$P9,cache=$REPO_CACHE" repo "/host$REPO" || fail "mount 9p share 'repo' at $REPO"
i=0
while [ "$i" -lt "${NSHARES:-0}" ]; do   # --share DIR: read-write, at its own host path
    eval "dir=\$SHARE_$i"
    [ -d "/host$dir" ] || fail "share $i: $dir is not a folder in the host root"
    mount -t 9p -o "$P9,cache=none" "share$i" "/host$dir" || fail "mount 9p share 'share$i' at $dir"
    i=$((i + 1))
done

ip link set lo up
if ip link add dev vcan0 type vcan 2>/dev/null; then
    say "vcan0 created with busybox ip"
elif chroot /host ip link add dev vcan0 type vcan; then
    say "vcan0 created with the host root's iproute2 ip"
else
    fail "ip link add dev vcan0 type vcan"
fi
ip link set vcan0 up || fail "ip link set vcan0 up"
[ -e /sys/class/net/vcan0 ] || fail "vcan0 missing after creation"

if [ "${GUEST_INIT:-sh}" = systemd ]; then
    # PID 1 becomes the host root's own systemd (switch_root), started on the unit the host
    # named, with the units the host wrote into the results share (they go to the runtime unit
    # folder /run/systemd/system). /var is a tmpfs (the host root is read-only; systemd and the
    # units' StateDirectory= and LogsDirectory= need it writable), so are /tmp (PrivateTmp=) and
    # /etc (a copy of the host's). The results share moves to /run/vm-results; the unit's
    # command writes its own rc there and powers the guest off.
    mount -t tmpfs -o mode=0755 tmpfs /host/var || fail "mount tmpfs on /var in the host root"
    mount -t tmpfs -o mode=1777 tmpfs /host/tmp || fail "mount tmpfs on /tmp in the host root"
    # /etc: a writable copy (ConfigurationDirectory=, systemd-sysusers), over the host's
    mkdir -p /etc-rw && mount -t tmpfs -o mode=0755 tmpfs /etc-rw && cp -a /host/etc/. /etc-rw/ \
        && mount -o bind /etc-rw /host/etc || fail "a writable copy of /etc over the host root's"
    mkdir -p /host/var/tmp /host/var/lib /host/var/log /host/var/cache && chmod 1777 /host/var/tmp
    ln -s /run /host/var/run && ln -s /run/lock /host/var/lock
    mkdir -p /host/run/systemd/system /host/run/vm-results
    cp -r /results/units/. /host/run/systemd/system/ || fail "copy the units into /run/systemd/system"
    cut -d' ' -f1 /proc/uptime > /results/t_start
    mount -o move /results /host/run/vm-results || fail "move the results share to /run/vm-results"
    say "switching root to the host's systemd (unit $SYSTEMD_UNIT)"
    exec switch_root /host /lib/systemd/systemd --unit="$SYSTEMD_UNIT"
    fail "switch_root to /lib/systemd/systemd"
fi

cp /results/cmd.sh /host/run/vcan-cmd.sh || fail "copy cmd.sh into the guest's /run"
cut -d' ' -f1 /proc/uptime > /results/t_start
say "running the command (output also in the host's results dir)"
chroot /host /bin/sh /run/vcan-cmd.sh > /results/output 2>&1 < /dev/null
rc=$?
cut -d' ' -f1 /proc/uptime > /results/t_end
echo "$rc" > /results/rc.tmp && mv /results/rc.tmp /results/rc
say "command exited with $rc; powering off"
sync
poweroff -f
reboot -f
