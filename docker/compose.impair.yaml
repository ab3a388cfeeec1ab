# Override of compose.yaml: real packet loss on every robot container's interfaces.
#
# Each `agent` replica adds iptables statistic DROP rules in its own network namespace
# (docker/impair.sh; needs NET_ADMIN, in that namespace only, dropped again before the
# robot starts) with probability FS_IMPAIR_LOSS per packet and direction. The router,
# field service and orchestrator are not impaired. A compose profile cannot do this (a
# profile switches services on and off; it cannot change an existing service's
# capabilities or entrypoint), hence an override file. `fluidswarm deploy --impair-loss P`
# uses it; by hand add `-f docker/compose.impair.yaml` and set FS_IMPAIR_LOSS.
services:
  agent:
    cap_add: [NET_ADMIN]
    environment:
      FS_IMPAIR_LOSS: ${FS_IMPAIR_LOSS:-0.01}
    volumes:
      - ./impair.sh:/opt/fluidswarm-docker/impair.sh:ro
    entrypoint: ["sh", "/opt/fluidswarm-docker/impair.sh"]
