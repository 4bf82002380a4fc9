#!/usr/bin/env bash
# Run the tests marked `vcan` against a real SocketCAN vcan0 (docs/vcan.md).
#
#   tests/vm/run_vcan_suite.sh [PYTEST_ARGS...]     (default args: the vcan test files, tests/test_vcan*.py)
#
# Where: on this host when its kernel has SocketCAN (vcan0 usable, or creatable as root); otherwise in
# ONE virtme-ng VM booting a Debian kernel that ships vcan.ko over the host's own filesystem
# (read-only root, private /tmp), with vcan0 created inside.
# Exit code: pytest's (run on host or in the VM); 77 when neither is possible (the message names what
# is missing); 70 when the VM did not get as far as running pytest (boot failure, time-out).
#
# Environment (all optional):
#   VCAN_MODE=auto|host|vm   force where to run (default auto: host if possible, else VM)
#   PYTHON=...               interpreter with the project's deps (default <repo>/.venv/bin/python)
#   VCAN_KERNEL=/boot/vmlinuz-X   guest kernel (default: newest /boot/vmlinuz-* with vcan.ko)
#   VNG=...                  vng executable (default: $PATH, then /opt/vng/bin/vng)
#   VCAN_VM_TIMEOUT=900      seconds before the VM is killed (boot + suite)
#   VCAN_VM_KVM=1            try KVM (default off: nested KVM hangs or aborts on this workplace)
#   VCAN_RTT=1               after the suite, print the vcan round trip (tests/vm/vcan_rtt.py)
set -u

EXIT_MISSING=77
EXIT_VM_FAILED=70
REPO=$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)
SELF="$REPO/tests/vm/run_vcan_suite.sh"
PY=${PYTHON:-$REPO/.venv/bin/python}
MARK="vcan-suite: pytest exit"

say() { printf '%s\n' "run_vcan_suite: $*" >&2; }
missing() { say "cannot run the vcan suite: $*"; exit "$EXIT_MISSING"; }

run_pytest() {  # [pytest args...]; runs in $REPO, prints timing, returns pytest's code
    local t0 t1 rc
    cd "$REPO" || return 2
    # only the vcan files: collecting all of tests/ costs ~50 s of imports under TCG
    [ $# -gt 0 ] || set -- tests/test_vcan*.py
    t0=$(date +%s.%N)
    PYTHONDONTWRITEBYTECODE=1 "$PY" -m pytest -m vcan -p no:cacheprovider -q -rs --durations=0 --durations-min=1.0 "$@"
    rc=$?
    t1=$(date +%s.%N)
    say "vcan suite took $(awk "BEGIN{printf \"%.1f\", $t1-$t0}") s (pytest exit $rc)"
    if [ "${VCAN_RTT:-0}" = 1 ]; then "$PY" "$REPO/tests/vm/vcan_rtt.py" vcan0 500; fi
    return "$rc"
}

# ---------------------------------------------------------------- inside the VM
if [ "${1:-}" = "--in-guest" ]; then
    shift
    say "guest kernel $(uname -r), $(nproc) CPUs"
    modprobe vcan || { echo "$MARK $EXIT_VM_FAILED (modprobe vcan failed)"; exit "$EXIT_VM_FAILED"; }
    ip link add dev vcan0 type vcan && ip link set up vcan0 \
        || { echo "$MARK $EXIT_VM_FAILED (cannot create vcan0)"; exit "$EXIT_VM_FAILED"; }
    run_pytest "$@"
    rc=$?
    echo "$MARK $rc"
    exit "$rc"
fi

[ -x "$PY" ] || missing "no Python at $PY (run \`make venv\` or set PYTHON=)"
MODE=${VCAN_MODE:-auto}
case "$MODE" in auto|host|vm) ;; *) missing "VCAN_MODE must be auto, host or vm (got '$MODE')";; esac

# ---------------------------------------------------------------- on this host
host_check() {  # sets WHY to why the host cannot run the suite ("" if it can); creates vcan0 as root
    WHY=$("$PY" -c 'import sys; sys.path.insert(0, sys.argv[1]); import _vcan; print(_vcan.socketcan_reason() or "")' \
          "$REPO/tests") || WHY="cannot run $PY"
    WHY=${WHY%%; run tests/vm/run_vcan_suite.sh*}
    [ -n "$WHY" ] && return
    "$PY" "$REPO/tests/_vcan.py" vcan0 >/dev/null && return
    if [ "$(id -u)" = 0 ]; then
        modprobe vcan 2>/dev/null
        if ip link add dev vcan0 type vcan 2>/dev/null; then
            CREATED_VCAN0=1
            ip link set up vcan0
            "$PY" "$REPO/tests/_vcan.py" vcan0 >/dev/null && return
        fi
    fi
    WHY=$("$PY" "$REPO/tests/_vcan.py" vcan0 | sed 's/^vcan: not usable on this host: //')
}

CREATED_VCAN0=0
WHY=""
if [ "$MODE" != vm ]; then
    host_check
    [ "$CREATED_VCAN0" = 1 ] && trap 'ip link del dev vcan0 2>/dev/null' EXIT
    if [ -z "$WHY" ]; then
        say "running vcan suite on this host (kernel $(uname -r)); vcan0 is usable"
        run_pytest "$@"
        exit $?
    fi
    [ "$MODE" = host ] && missing "VCAN_MODE=host but: $WHY"
    say "host cannot run it ($WHY); trying a virtme-ng VM"
fi

# ---------------------------------------------------------------- in a VM
VNG_BIN=${VNG:-$(command -v vng || true)}
[ -n "$VNG_BIN" ] || { [ -x /opt/vng/bin/vng ] && VNG_BIN=/opt/vng/bin/vng; }
[ -n "$VNG_BIN" ] && [ -x "$VNG_BIN" ] || missing "no vng: install virtme-ng (python3 -m venv /opt/vng && /opt/vng/bin/pip install virtme-ng)"
PATH="$(dirname "$VNG_BIN"):$PATH"   # vng runs virtme-run from its own bin directory
command -v qemu-system-x86_64 >/dev/null || missing "no qemu-system-x86_64 (Debian package qemu-system-x86)"
command -v busybox >/dev/null || missing "no busybox (Debian package busybox-static)"

has_vcan() { [ -n "$(find "/lib/modules/$1" -name 'vcan.ko*' -print -quit 2>/dev/null)" ]; }
if [ -n "${VCAN_KERNEL:-}" ]; then
    KERNEL=$VCAN_KERNEL
    KVER=${KERNEL##*/vmlinuz-}
    [ -r "$KERNEL" ] || missing "VCAN_KERNEL=$KERNEL is not readable"
    has_vcan "$KVER" || missing "no vcan.ko under /lib/modules/$KVER for VCAN_KERNEL=$KERNEL"
else
    KERNEL=""
    for k in $(ls -v /boot/vmlinuz-* 2>/dev/null | tac); do
        if has_vcan "${k##*/vmlinuz-}"; then KERNEL=$k; break; fi
    done
    [ -n "$KERNEL" ] || missing "no /boot/vmlinuz-* with vcan.ko in /lib/modules (Debian package linux-image-amd64)"
    KVER=${KERNEL##*/vmlinuz-}
fi

KVM_FLAG=--disable-kvm
[ "${VCAN_VM_KVM:-0}" = 1 ] && KVM_FLAG=""
GUEST_CMD=$(printf '%q ' bash "$SELF" --in-guest "$@")
if [ -n "${PYTHON:-}" ]; then GUEST_CMD="PYTHON=$(printf '%q' "$PY") $GUEST_CMD"; fi
if [ "${VCAN_RTT:-0}" = 1 ]; then GUEST_CMD="VCAN_RTT=1 $GUEST_CMD"; fi
OUT=$(mktemp "${TMPDIR:-/tmp}/vcan-vm.XXXXXX")
trap 'rm -f "$OUT"' EXIT

say "running vcan suite inside virtme-ng VM (kernel $KVER, ${KVM_FLAG:-kvm}, 2 CPUs, 2G)"
t0=$(date +%s.%N)
set -o pipefail
# vng wants no terminal here; strip the console's CRs so a CI log reads cleanly
timeout -k 10 "${VCAN_VM_TIMEOUT:-900}" \
    "$VNG_BIN" $KVM_FLAG --cpus 2 --memory 2G --run "$KERNEL" --user root --cwd "$REPO" \
    --exec "$GUEST_CMD" </dev/null 2>&1 | tr -d '\r' | tee "$OUT"
vng_rc=${PIPESTATUS[0]}
set +o pipefail
t1=$(date +%s.%N)
say "VM boot + suite took $(awk "BEGIN{printf \"%.1f\", $t1-$t0}") s (vng exit $vng_rc)"

rc=$(sed -n "s/^$MARK \([0-9]*\).*/\1/p" "$OUT" | tail -n 1)
if [ -z "$rc" ]; then
    [ "$vng_rc" = 124 ] && say "the VM timed out after ${VCAN_VM_TIMEOUT:-900} s"
    say "the VM did not run the suite (vng exit $vng_rc); see its output above"
    exit "$EXIT_VM_FAILED"
fi
exit "$rc"
