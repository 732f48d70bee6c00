#!/usr/bin/env bash
# A swarm over K "hosts": K network namespaces joined by a bridge (in a namespace of its
# own), each with its own address 10.201.0.(k+1)/24, then derg_run in host 0 (sim_world,
# radio_bridge as the Crazyradio at the drones' computer, the recorder, the goal player)
# with the agents split over hosts 1..K-1 (one derg_swarm each). DDS discovers its peers
# over that subnet only (ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET inside the namespaces, UDP
# only: no shared memory between hosts); the machine's own interfaces are not in any of
# them. Needs root (CAP_NET_ADMIN).
#
#   bash scripts/multihost.sh [--hosts K] [--netem 'delay 20ms 5ms loss 10%']
#                             [--netem-user 'delay 20ms 5ms loss 10%'] [--drop PCT]
#                             SCENARIO OUT [derg_run options]
#
# --netem ARGS       tc netem on every host's link (its egress: a packet between two hosts
#                    crosses one netem, its sender's); needs the kernel's sch_netem.
# --netem-user ARGS  the same delay, jitter and loss in user space, for kernels without
#                    sch_netem: every host's outgoing packets on eth0 go through an
#                    iptables NFQUEUE rule to scripts/nfq_netem.py (SCHED_RR 60), which
#                    holds or drops each one. Needs iptables, libnetfilter-queue-dev and
#                    requirements-netem.txt (installed into .venv here).
# --drop PCT         drop PCT % of every host's outgoing packets with nftables (numgen
#                    random), for kernels without netem.
# Writes OUT/links.json: each host's link counters and qdisc statistics after the run, and
# with --netem-user OUT/netem_h<k>.json: what each host's delayer saw, dropped and delayed.
# Every namespace it made is removed on exit, Ctrl-C and SIGTERM included.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
hosts=3 netem='' netem_user='' drop=''
while [ $# -gt 0 ]; do
  case "$1" in
    --hosts) hosts="$2"; shift 2 ;;
    --netem) netem="$2"; shift 2 ;;
    --netem-user) netem_user="$2"; shift 2 ;;
    --drop) drop="$2"; shift 2 ;;
    *) break ;;
  esac
done
if [ $# -lt 2 ]; then
  sed -n '2,26p' "$0" | sed 's/^# \{0,1\}//'; exit 2
fi
scenario="$1" out="$2"; shift 2
if [ "$(id -u)" != 0 ]; then
  echo "multihost.sh: needs root to create network namespaces" >&2; exit 2
fi
if ! [[ "$hosts" =~ ^[0-9]+$ ]] || [ "$hosts" -lt 2 ] || [ "$hosts" -gt 50 ]; then
  echo "multihost.sh: --hosts $hosts: expected 2-50 (host 0 and at least one agent host)" >&2
  exit 2
fi
if [ -n "$drop" ] && ! [[ "$drop" =~ ^[0-9]+$ && "$drop" -le 100 ]]; then
  echo "multihost.sh: --drop $drop: expected a whole percentage 0-100" >&2; exit 2
fi
bash scripts/setup_venv.sh
. scripts/env.sh
if [ -n "$netem_user" ]; then
  command -v iptables > /dev/null || {
    echo "multihost.sh: --netem-user needs iptables (apt-get install iptables)" >&2; exit 2; }
  if ! .venv/bin/python -c 'import netfilterqueue' 2>/dev/null; then
    [ -e /usr/include/libnetfilter_queue/libnetfilter_queue.h ] || {
      echo "multihost.sh: --netem-user needs libnetfilter-queue-dev to build NetfilterQueue" \
           "(apt-get install libnetfilter-queue-dev)" >&2; exit 2; }
    .venv/bin/python -m pip install -q -r requirements-netem.txt
  fi
  .venv/bin/python scripts/nfq_netem.py --netem "$netem_user" --check || exit 2
  mkdir -p "$out"
fi
if [ -n "$drop" ] && ! command -v nft > /dev/null; then
  echo "multihost.sh: --drop needs nft (apt-get install nftables)" >&2; exit 2
fi
tag="d$$"                     # this run's names: several runs may share the machine
switch="${tag}sw"
made=()
delayers=()
stop_delayers() {            # each writes OUT/netem_h<k>.json as it stops
  for pid in "${delayers[@]}"; do kill -TERM "$pid" 2>/dev/null || true; done
  for pid in "${delayers[@]}"; do wait "$pid" 2>/dev/null || true; done
  delayers=()
}
cleanup() {
  trap - EXIT INT TERM
  stop_delayers
  for ns in "${made[@]}"; do ip netns del "$ns" 2>/dev/null || true; done
}
trap cleanup EXIT
trap 'cleanup; exit 130' INT
trap 'cleanup; exit 143' TERM
ip netns add "$switch"; made+=("$switch")
ip -n "$switch" link add br0 type bridge
ip -n "$switch" link set br0 up
names=()
for k in $(seq 0 $((hosts - 1))); do
  ns="${tag}h$k"
  ip netns add "$ns"; made+=("$ns"); names+=("$ns")
  ip link add "${tag}a$k" type veth peer name "${tag}b$k"
  ip link set "${tag}a$k" netns "$ns"
  ip link set "${tag}b$k" netns "$switch"
  ip -n "$ns" link set "${tag}a$k" name eth0
  ip -n "$switch" link set "${tag}b$k" name "h$k" master br0 up
  ip -n "$ns" addr add "10.201.0.$((k + 1))/24" dev eth0
  ip -n "$ns" link set lo up
  ip -n "$ns" link set eth0 up
  ip -n "$ns" route add 224.0.0.0/4 dev eth0        # DDS discovery's multicast
  if [ -n "$netem" ]; then
    # shellcheck disable=SC2086
    if ! ip netns exec "$ns" tc qdisc add dev eth0 root netem $netem 2>/dev/null; then
      echo "multihost.sh: tc netem $netem failed: this kernel has no sch_netem" \
           "(CONFIG_NET_SCH_NETEM); --drop PCT imposes loss alone with nftables" >&2
      exit 3
    fi
  fi
  if [ -n "$netem_user" ]; then
    ready="$out/.netem_h$k.ready"; rm -f "$ready"
    ip netns exec "$ns" .venv/bin/python scripts/nfq_netem.py --queue 0 --netem "$netem_user" \
      --seed "$k" --realtime 60 --stats "$out/netem_h$k.json" --ready "$ready" &
    delayers+=("$!")
    for _ in $(seq 100); do [ -e "$ready" ] && break; sleep 0.1; done
    if ! [ -e "$ready" ]; then
      echo "multihost.sh: the user-space netem of $ns did not bind its queue" >&2; exit 3
    fi
    rm -f "$ready"
    ip netns exec "$ns" iptables -A OUTPUT -o eth0 -j NFQUEUE --queue-num 0
  fi
  if [ -n "$drop" ]; then
    ip netns exec "$ns" nft -f - <<EOF
table inet derg_link {
  chain out {
    type filter hook output priority 0; policy accept;
    oifname "eth0" numgen random mod 100 < $drop counter drop
  }
}
EOF
  fi
done
agents=$(IFS=,; echo "${names[*]:1}")
echo "multihost.sh: hosts ${names[*]} on 10.201.0.0/24 (agents on $agents)" \
     "${netem:+netem '$netem'}${netem_user:+user-space netem '$netem_user'}${drop:+drop $drop %}"
code=0
ip netns exec "${names[0]}" .venv/bin/python -m derg_ros.nodes.derg_run "$scenario" \
  --out "$out" --domain-id "$ROS_DOMAIN_ID" --agent-netns "$agents" "$@" || code=$?
{
  echo '{'
  for k in $(seq 0 $((hosts - 1))); do
    ns="${names[$k]}"
    printf '"h%d": {"address": "10.201.0.%d", "link": %s, "qdisc": %s, "nft": %s}' "$k" \
      $((k + 1)) "$(ip -n "$ns" -s -j link show eth0)" \
      "$(ip netns exec "$ns" tc -s -j qdisc show dev eth0)" \
      "$(ip netns exec "$ns" nft -j list ruleset 2>/dev/null || echo null)"
    [ "$k" -lt $((hosts - 1)) ] && echo ','
  done
  echo '}'
} > "$out/links.json"
stop_delayers
exit "$code"
