#!/usr/bin/env bash
# Run the SocketCAN-marked tests (pytest -m socketcan) on real vcan interfaces.
#
# Natively where this kernel has AF_CAN and vcan0..vcan3 exist or can be made; otherwise inside
# a small throwaway qemu VM (software emulation, TCG): the Debian kernel from linux-image-amd64's
# current package (downloaded and extracted, never installed), an initramfs of busybox-static plus
# the virtio/9p/CAN modules, the host root shared read-only over virtio-9p, the guest chrooted into
# it running this repository's venv Python. See tools/README.md.
#
# usage: tools/vcan_vm.sh [--venv DIR] [--repo DIR] [--vm|--native] [--timeout S] [-- PYTEST ARGS...]
# exit:  pytest's exit code (0 when all passed); 1 also when the tests were skipped on real vcan,
#        2 for a usage or setup error, 124 when the VM ran past its timeout.
set -euo pipefail

PROG=vcan_vm
say() { echo "$PROG: $*"; }
die() { echo "$PROG: error: $*" >&2; echo "$PROG: SocketCAN tests NOT run ($*)"; exit 2; }

usage() {
  sed -n '2,12p' "$0" | sed 's/^# \{0,1\}//'
  cat <<EOF

options:
  --venv DIR     virtual environment whose Python runs the tests
                 (default: \$VIRTUAL_ENV, else REPO/.venv-ci, else REPO/.venv)
  --repo DIR     repository root (default: the one holding this script)
  --vm           always use the VM, even where the kernel has AF_CAN
  --native       never use the VM (fail where the kernel has no AF_CAN)
  --timeout S    hard limit on the VM's run in seconds (default 900)
  -- ARGS        passed to pytest instead of the default selection (the test files
                 that use the socketcan mark)
environment: FOOTFALL_VCAN_VM_CACHE (cache dir, default \${XDG_CACHE_HOME:-\$HOME/.cache}/footfall-vcan-vm),
             FOOTFALL_VCAN_VM_SMP (vCPUs, default 2), FOOTFALL_VCAN_VM_MEM (MiB, default 2048),
             FOOTFALL_VCAN_VM_CMD (debugging: a shell command run in the guest, in the repo, instead of pytest)
EOF
}

REPO=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
VENV=${VIRTUAL_ENV:-}
MODE=auto
TIMEOUT=900
PYTEST_USER=()
while [ $# -gt 0 ]; do
  case "$1" in
    --venv) VENV=${2:?--venv needs a directory}; shift 2 ;;
    --venv=*) VENV=${1#*=}; shift ;;
    --repo) REPO=${2:?--repo needs a directory}; shift 2 ;;
    --repo=*) REPO=${1#*=}; shift ;;
    --vm) MODE=vm; shift ;;
    --native) MODE=native; shift ;;
    --timeout) TIMEOUT=${2:?--timeout needs seconds}; shift 2 ;;
    --timeout=*) TIMEOUT=${1#*=}; shift ;;
    -h|--help) usage; exit 0 ;;
    --) shift; PYTEST_USER=("$@"); break ;;
    *) echo "$PROG: unknown argument '$1'" >&2; usage >&2; exit 2 ;;
  esac
done

REPO=$(cd "$REPO" && pwd) || die "no repository at $REPO"
if [ -z "$VENV" ]; then
  for v in "$REPO/.venv-ci" "$REPO/.venv"; do
    if [ -x "$v/bin/python" ]; then VENV=$v; break; fi
  done
fi
[ -n "$VENV" ] && [ -x "$VENV/bin/python" ] || die "no virtual environment: pass --venv DIR or activate one (tried \$VIRTUAL_ENV, $REPO/.venv-ci, $REPO/.venv)"
VENV=$(cd "$VENV" && pwd)
PY=$VENV/bin/python
CACHE=${FOOTFALL_VCAN_VM_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/footfall-vcan-vm}
case "$CACHE/" in "$REPO"/*) die "the cache dir $CACHE must not be inside the repository" ;; esac
mkdir -p "$CACHE"
T0=$(date +%s)

# the tests: by default every test file that uses the socketcan mark, selected with -m socketcan
if [ ${#PYTEST_USER[@]} -gt 0 ]; then
  PYTEST_ARGS=("${PYTEST_USER[@]}")
else
  mapfile -t TEST_FILES < <(cd "$REPO" && grep -l -E 'mark\.socketcan' tests/test_*.py 2>/dev/null | sort)
  [ ${#TEST_FILES[@]} -gt 0 ] || die "no test file in $REPO/tests uses @pytest.mark.socketcan"
  PYTEST_ARGS=(-q -m socketcan "${TEST_FILES[@]}")
fi
PYTEST_ARGS=(-p no:cacheprovider "${PYTEST_ARGS[@]}")

# ------------------------------------------------------------------------------ summary
finish() {  # finish WHERE RC LOGFILE
  local where=$1 rc=$2 log=$3 line
  if [ -n "${FOOTFALL_VCAN_VM_CMD:-}" ]; then
    say "FOOTFALL_VCAN_VM_CMD on real vcan ($where): exit $rc; $(( $(date +%s) - T0 )) s in all; log $log"
    exit "$rc"
  fi
  line=$(grep -E '(passed|failed|error|skipped|deselected|no tests ran)' "$log" 2>/dev/null | grep -E ' in [0-9.]+s' | tail -1 | sed -E 's/^=+ //; s/ =+$//' || true)
  [ -n "$line" ] || line="no pytest summary (see $log)"
  if [ "$rc" = 0 ] && grep -qE '^SKIPPED' "$log"; then
    say "the SocketCAN tests were skipped on real vcan ($where): that is a failure here"
    rc=1
  fi
  if [ "$rc" = 0 ] && ! grep -qE '[0-9]+ passed' <<<"$line"; then
    rc=1
  fi
  local status=PASSED
  [ "$rc" = 0 ] || status=FAILED
  say "SocketCAN tests on real vcan ($where): $status: $line; pytest exit $rc; $(( $(date +%s) - T0 )) s in all; log $log"
  exit "$rc"
}

# ------------------------------------------------------------------------------ native
af_can_ok() {
  "$PY" - <<'EOF' 2>/dev/null
import socket
socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
EOF
}

CREATED=()
cleanup_native() {
  for ch in "${CREATED[@]}"; do ip link del dev "$ch" 2>/dev/null || true; done
}

native_vcan_ok() {
  command -v ip >/dev/null 2>&1 || return 1
  local ch
  for i in 0 1 2 3; do
    ch=vcan$i
    if ! ip link show dev "$ch" >/dev/null 2>&1; then
      modprobe vcan 2>/dev/null || true
      ip link add dev "$ch" type vcan 2>/dev/null || return 1
      CREATED+=("$ch")
    fi
    ip link set dev "$ch" up 2>/dev/null || return 1
  done
}

run_native() {
  local log=$CACHE/native-pytest.log rc
  trap cleanup_native EXIT
  say "kernel $(uname -r) has AF_CAN: running natively on vcan0..vcan3 with $PY"
  set +e
  if [ -n "${FOOTFALL_VCAN_VM_CMD:-}" ]; then
    (cd "$REPO" && /bin/bash -c "$FOOTFALL_VCAN_VM_CMD") 2>&1 | tee "$log"
  else
    (cd "$REPO" && PYTHONDONTWRITEBYTECODE=1 "$PY" -m pytest "${PYTEST_ARGS[@]}") 2>&1 | tee "$log"
  fi
  rc=${PIPESTATUS[0]}
  set -e
  finish "native, kernel $(uname -r)" "$rc" "$log"
}

if [ "$MODE" != vm ]; then
  if af_can_ok && native_vcan_ok; then
    run_native
  elif [ "$MODE" = native ]; then
    cleanup_native
    die "--native: this kernel has no AF_CAN or vcan0..vcan3 cannot be made (ip link add dev vcan0 type vcan)"
  fi
  cleanup_native
  CREATED=()
fi

# the guest sees the host root read-only but mounts fresh /tmp, /dev/shm and /run of its own
for d in "$REPO" "$VENV"; do
  case "$d/" in
    /tmp/*|/dev/shm/*|/run/*) die "$d is under /tmp, /dev/shm or /run, which the VM replaces with its own empty mounts: put the checkout and its venv elsewhere (or use --native on a kernel with AF_CAN)" ;;
  esac
done

# ------------------------------------------------------------------------------ VM: one at a time
exec 9>"$CACHE/lock"
if ! flock -n 9; then
  say "another vcan_vm run holds $CACHE/lock: waiting for it (one VM at a time)"
  flock -w "$TIMEOUT" 9 || die "still locked after ${TIMEOUT}s: $CACHE/lock"
fi

# ------------------------------------------------------------------------------ VM: tools
need_pkgs=()
command -v qemu-system-x86_64 >/dev/null 2>&1 || need_pkgs+=(qemu-system-x86)
dpkg -s busybox-static >/dev/null 2>&1 || need_pkgs+=(busybox-static)
[ -e /usr/share/seabios/bios-256k.bin ] || [ -e /usr/share/qemu/bios-256k.bin ] || need_pkgs+=(seabios)
if [ ${#need_pkgs[@]} -gt 0 ]; then
  say "installing ${need_pkgs[*]} (apt-get)"
  [ "$(id -u)" = 0 ] || die "need root to apt-get install ${need_pkgs[*]}"
  export DEBIAN_FRONTEND=noninteractive
  if ! apt-get install -y -qq --no-install-recommends "${need_pkgs[@]}" >"$CACHE/apt.log" 2>&1; then
    apt-get update -qq >>"$CACHE/apt.log" 2>&1 || true
    apt-get install -y -qq --no-install-recommends "${need_pkgs[@]}" >>"$CACHE/apt.log" 2>&1 \
      || { tail -5 "$CACHE/apt.log" >&2; die "apt-get install ${need_pkgs[*]} failed (see $CACHE/apt.log)"; }
  fi
fi
BUSYBOX=/bin/busybox
[ -x "$BUSYBOX" ] || BUSYBOX=$(command -v busybox) || die "no busybox"

# ------------------------------------------------------------------------------ VM: kernel
# The current kernel package that linux-image-amd64 depends on, downloaded once into the cache.
kpkg_current() { apt-cache depends linux-image-amd64 2>/dev/null | awk '/Depends: linux-image-[0-9]/ {print $2; exit}'; }
KPKG=$(kpkg_current || true)
if [ -z "$KPKG" ] && ! ls "$CACHE"/kernel/*/.complete >/dev/null 2>&1; then
  say "apt-get update (to find linux-image-amd64)"
  apt-get update -qq >"$CACHE/apt.log" 2>&1 || true
  KPKG=$(kpkg_current || true)
fi
if [ -z "$KPKG" ]; then  # no package lists: take the newest kernel already in the cache
  KPKG=$(ls -t "$CACHE"/kernel/*/.complete 2>/dev/null | head -1 | xargs -r dirname | xargs -r basename || true)
  [ -n "$KPKG" ] || die "cannot find linux-image-amd64's kernel package (apt-cache) and none is cached"
fi
KDIR=$CACHE/kernel/$KPKG
if [ ! -e "$KDIR/.complete" ]; then
  say "downloading $KPKG (apt-get download, extracted with dpkg -x, not installed)"
  rm -rf "$KDIR"; mkdir -p "$KDIR/deb"
  (cd "$KDIR/deb" && apt-get download "$KPKG" >"$KDIR/download.log" 2>&1) \
    || { apt-get update -qq >/dev/null 2>&1 || true; (cd "$KDIR/deb" && apt-get download "$KPKG" >"$KDIR/download.log" 2>&1); } \
    || die "apt-get download $KPKG failed (see $KDIR/download.log)"
  dpkg -x "$KDIR"/deb/*.deb "$KDIR/root"
  rm -rf "$KDIR/deb"
  touch "$KDIR/.complete"
fi
VMLINUZ=$(ls "$KDIR"/root/boot/vmlinuz-* 2>/dev/null | head -1 || true)
[ -n "$VMLINUZ" ] || die "no vmlinuz in $KDIR"
KVER=${VMLINUZ##*/vmlinuz-}
MODDIR=$KDIR/root/lib/modules/$KVER

# ------------------------------------------------------------------------------ VM: initramfs
# busybox-static, /init, and these modules (their dependencies first, read from each module's
# .modinfo); a module built into this kernel (modules.builtin) or absent from it is skipped.
WANT_MODULES="virtio_ring virtio virtio_pci_modern_dev virtio_pci_legacy_dev virtio_pci 9pnet 9pnet_virtio netfs fscache 9p can can-raw can-bcm can-dev vcan"

read -r -d '' GUEST_INIT <<'INIT' || true
#!/bin/busybox sh
/bin/busybox mkdir -p /bin /sbin /proc /sys /dev /host /job /tmp
/bin/busybox --install -s /bin
export PATH=/bin:/sbin
mount -t proc proc /proc
mount -t sysfs sys /sys
mount -t devtmpfs dev /dev 2>/dev/null
exec >/dev/console 2>&1 </dev/null
log() { echo "vcan-vm guest [$(cut -d" " -f1 /proc/uptime) s]: $*"; }
fail() { log "$*"; echo "vcan-vm guest: $*" >>/job/guest.log 2>/dev/null; sync; poweroff -f; reboot -f; }
while read -r m; do
  [ -n "$m" ] || continue
  insmod "/lib/modules/$m.ko" 2>/tmp/insmod.err || { grep -q 'File exists' /tmp/insmod.err || log "insmod $m: $(cat /tmp/insmod.err)"; }
done </modules.list
O=trans=virtio,version=9p2000.L,msize=262144
mount -t 9p -o "$O,cache=none" job /job || fail "cannot mount the job share"
mount -t 9p -o "$O,ro,cache=loose" hostroot /host || fail "cannot mount the host root"
H=/host
mount -t proc proc $H/proc
mount -t sysfs sys $H/sys
mount -t devtmpfs dev $H/dev
mkdir -p $H/dev/shm $H/dev/pts
mount -t tmpfs -o mode=1777 shm $H/dev/shm
mount -t devpts devpts $H/dev/pts 2>/dev/null
mount -t tmpfs -o mode=1777 tmp $H/tmp
mount -t tmpfs run $H/run 2>/dev/null
mkdir -p $H/tmp/job
mount --bind /job $H/tmp/job || fail "cannot bind the job share"
ip link set lo up
for i in 0 1 2 3; do
  ip link add dev vcan$i type vcan 2>/dev/null || chroot $H ip link add dev vcan$i type vcan || fail "cannot create vcan$i"
  ip link set vcan$i up || fail "cannot bring vcan$i up"
done
log "kernel $(uname -r), vcan0..vcan3 up; running /tmp/job/cmd.sh in the host root"
chroot $H /bin/bash /tmp/job/cmd.sh
[ -e /job/rc ] || echo 125 >/job/rc
sync
umount $H/tmp/job 2>/dev/null
umount /job 2>/dev/null
poweroff -f
reboot -f
INIT

INIT_HASH=$(printf '%s\n%s\n%s' "$GUEST_INIT" "$WANT_MODULES" "$(cksum <"$BUSYBOX")" | cksum | cut -d' ' -f1)
INITRD=$CACHE/initramfs-$KVER-$INIT_HASH.cpio.gz

mod_file() {  # mod_file NAME: path of NAME.ko* under MODDIR ('-' and '_' alike), or nothing
  local n=$1 a=${1//-/_} b=${1//_/-}
  find "$MODDIR/kernel" \( -name "$a.ko" -o -name "$a.ko.*" -o -name "$b.ko" -o -name "$b.ko.*" \) -print -quit 2>/dev/null
}
mod_builtin() {
  local a=${1//-/_} b=${1//_/-}
  grep -qE "/($a|$b)\.ko$" "$MODDIR/modules.builtin" 2>/dev/null
}
mod_cat() {  # the module's bytes, decompressed
  case "$1" in
    *.ko.xz) xz -dc "$1" ;;
    *.ko.zst) zstd -dcq "$1" ;;
    *.ko.gz) gzip -dc "$1" ;;
    *) cat "$1" ;;
  esac
}
declare -A MOD_SEEN=()
MOD_ORDER=()
mod_add() {  # depth first: dependencies before the module
  local m=$1 f dep deps
  local key=${m//-/_}
  [ -z "${MOD_SEEN[$key]:-}" ] || return 0
  MOD_SEEN[$key]=1
  if mod_builtin "$m"; then return 0; fi
  f=$(mod_file "$m")
  if [ -z "$f" ]; then say "module $m: not in kernel $KVER, skipped"; return 0; fi
  deps=$(mod_cat "$f" | tr '\0' '\n' | sed -n 's/^depends=//p' | head -1 | tr ',' ' ' || true)
  for dep in $deps; do mod_add "$dep"; done
  MOD_ORDER+=("$key:$f")
}

if [ ! -e "$INITRD" ]; then
  say "building the initramfs for $KVER"
  WORK=$(mktemp -d "$CACHE/initramfs.XXXXXX")
  mkdir -p "$WORK/bin" "$WORK/lib/modules"
  cp "$BUSYBOX" "$WORK/bin/busybox"
  printf '%s\n' "$GUEST_INIT" >"$WORK/init"
  chmod 755 "$WORK/init" "$WORK/bin/busybox"
  for m in $WANT_MODULES; do mod_add "$m"; done
  : >"$WORK/modules.list"
  for e in "${MOD_ORDER[@]}"; do
    mod_cat "${e#*:}" >"$WORK/lib/modules/${e%%:*}.ko"
    echo "${e%%:*}" >>"$WORK/modules.list"
  done
  (cd "$WORK" && find . | "$BUSYBOX" cpio -o -H newc 2>/dev/null | gzip -1) >"$INITRD.tmp.$$"
  mv "$INITRD.tmp.$$" "$INITRD"
  say "initramfs: modules $(tr '\n' ' ' <"$WORK/modules.list")"
  rm -rf "$WORK"
  # older initramfs images of this cache are stale now
  find "$CACHE" -maxdepth 1 -name 'initramfs-*.cpio.gz' ! -name "${INITRD##*/}" -delete 2>/dev/null || true
fi

# ------------------------------------------------------------------------------ VM: the job
JOB=$(mktemp -d "$CACHE/job.XXXXXX")
trap 'rm -rf "$JOB"' EXIT
{
  echo '#!/bin/bash'
  echo 'export PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin'
  echo 'export HOME=/tmp/home LANG=C.UTF-8 PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 MPLCONFIGDIR=/tmp/mpl'
  # every file access is a 9p round trip under emulation: skip pytest's scan of all installed
  # distributions for plugins (about 20 s); PYTEST_DISABLE_PLUGIN_AUTOLOAD= (empty) turns it back on
  printf 'export PYTEST_DISABLE_PLUGIN_AUTOLOAD=%q\n' "${PYTEST_DISABLE_PLUGIN_AUTOLOAD-1}"
  printf 'export VIRTUAL_ENV=%q FOOTFALL_VCAN_VM=1\n' "$VENV"
  [ -z "${FOOTFALL_RUN_SLOW:-}" ] || printf 'export FOOTFALL_RUN_SLOW=%q\n' "$FOOTFALL_RUN_SLOW"
  echo 'mkdir -p "$HOME" "$MPLCONFIGDIR"'
  printf 'cd %q || { echo "no repository at %q"; echo 2 >/tmp/job/rc; exit 2; }\n' "$REPO" "$REPO"
  if [ -n "${FOOTFALL_VCAN_VM_CMD:-}" ]; then  # debugging: any command instead of pytest
    printf '{ /bin/bash -c %q; echo $? >/tmp/job/rc; } 2>&1 | tee /tmp/job/pytest.log\n' "$FOOTFALL_VCAN_VM_CMD"
  else
    printf '{ %q -m pytest' "$PY"
    printf ' %q' "${PYTEST_ARGS[@]}"
    echo '; echo $? >/tmp/job/rc; } 2>&1 | tee /tmp/job/pytest.log'
  fi
} >"$JOB/cmd.sh"

BIOSDIR=/usr/share/seabios
[ -e "$BIOSDIR/bios-256k.bin" ] || BIOSDIR=/usr/share/qemu
SMP=${FOOTFALL_VCAN_VM_SMP:-2}
MEM=${FOOTFALL_VCAN_VM_MEM:-2048}
CONSOLE=$CACHE/last-console.log
say "booting $KPKG under qemu TCG ($SMP vCPU, $MEM MiB, limit ${TIMEOUT}s): host root read-only over 9p, python $PY"
QEMU=(qemu-system-x86_64 -L "$BIOSDIR" -L /usr/share/qemu
  -machine pc -accel tcg,thread=multi -cpu max -smp "$SMP" -m "$MEM"
  -nodefaults -no-user-config -display none -serial stdio -monitor none -no-reboot
  -kernel "$VMLINUZ" -initrd "$INITRD"
  -append "console=ttyS0 quiet loglevel=3 panic=-1 random.trust_cpu=on rdinit=/init"
  -fsdev "local,id=hostroot,path=/,security_model=none,readonly=on,multidevs=remap"
  -device "virtio-9p-pci,fsdev=hostroot,mount_tag=hostroot"
  -fsdev "local,id=job,path=$JOB,security_model=none,multidevs=remap"
  -device "virtio-9p-pci,fsdev=job,mount_tag=job")
set +e
timeout -k 10 "$TIMEOUT" "${QEMU[@]}" </dev/null 2>"$CACHE/qemu.err" | tr -d '\r' | tee "$CONSOLE"
QRC=${PIPESTATUS[0]}
set -e
LOG=$CACHE/vm-pytest.log
if [ -e "$JOB/pytest.log" ]; then cp "$JOB/pytest.log" "$LOG"; else : >"$LOG"; fi
# whatever the guest wrote under /tmp/job (a FOOTFALL_VCAN_VM_CMD's report, say) is kept here
rm -rf "$CACHE/last-job" && cp -r "$JOB" "$CACHE/last-job" 2>/dev/null || true
if [ "$QRC" = 124 ] || [ "$QRC" = 137 ]; then
  say "the VM ran past its ${TIMEOUT}s limit and was stopped (console: $CONSOLE)"
  say "SocketCAN tests on real vcan (vm): FAILED: timed out after ${TIMEOUT}s; $(( $(date +%s) - T0 )) s in all"
  exit 124
fi
if [ ! -s "$JOB/rc" ]; then
  [ ! -s "$CACHE/qemu.err" ] || sed 's/^/qemu: /' "$CACHE/qemu.err" | tail -20
  [ ! -s "$JOB/guest.log" ] || cat "$JOB/guest.log"
  say "SocketCAN tests on real vcan (vm): FAILED: the VM ended without a result (qemu exit $QRC; console: $CONSOLE)"
  exit 1
fi
RC=$(tr -dc '0-9' <"$JOB/rc")
finish "vm, kernel $KVER under qemu TCG" "${RC:-1}" "$LOG"
