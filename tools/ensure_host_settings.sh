#!/usr/bin/env bash
# Host settings the bench needs. lcm-logger must not drop messages while the
# controller and the plant run flat out: at 10x real time the rig produces
# ~30 000 packets a second, and Linux's default receive buffer cap (208 KB,
# ~100 small packets) overflows if the logger is descheduled for a few ms.
# As root this raises net.core.rmem_max; otherwise it prints the line to run.
set -euo pipefail
want=16777216
have=$(cat /proc/sys/net/core/rmem_max 2>/dev/null || echo 0)
[ "$have" -ge "$want" ] && exit 0
if [ "$(id -u)" -eq 0 ]; then
  if sysctl -q -w net.core.rmem_max=$want 2>/dev/null; then
    echo "ensure_host_settings: net.core.rmem_max $have -> $want (so that lcm-logger keeps every message)"
    exit 0
  fi
fi
echo "ensure_host_settings: net.core.rmem_max is $have; lcm-logger may drop messages under load." >&2
echo "run as root:  sudo sysctl -w net.core.rmem_max=$want" >&2
