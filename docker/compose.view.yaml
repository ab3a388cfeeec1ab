# Override of compose.yaml: the run's router reachable from this host's loopback, for the
# live view (`fluidswarm deploy --view`, docs/view.md). The port is published on 127.0.0.1
# only; the viewer that connects authenticates as the `viewer` role, which the run's ACL
# lets ask for frames and the scene and nothing else (docs/security.md).
services:
  router:
    ports:
      - "127.0.0.1:${FS_VIEW_ROUTER_PORT:?set FS_VIEW_ROUTER_PORT}:7447"
