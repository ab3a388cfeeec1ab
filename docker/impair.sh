#!/bin/sh
# Entrypoint of an impaired robot container (docker/compose.impair.yaml): real packet
# loss on this container's own network namespace, then the robot without NET_ADMIN.
#
#   FS_IMPAIR_LOSS  probability (0..1) that a packet is dropped, each direction
#                   (iptables statistic match; loopback is spared)
#
# Under zenoh's TCP links a dropped packet is retransmitted: it becomes delay (the
# retransmission timeout, >= 200 ms), not loss (docs/deploy.md, "Impairment").
set -eu
loss=${FS_IMPAIR_LOSS:?set FS_IMPAIR_LOSS}
iptables -A INPUT -i lo -j ACCEPT
iptables -A INPUT -m statistic --mode random --probability "$loss" -j DROP
iptables -A OUTPUT -o lo -j ACCEPT
iptables -A OUTPUT -m statistic --mode random --probability "$loss" -j DROP
echo "impair: dropping packets with probability $loss in and out" >&2
# The capability was only for the rules: the robot cannot lift its own impairment.
exec setpriv --inh-caps=-net_admin --bounding-set=-net_admin fluidswarm "$@"
