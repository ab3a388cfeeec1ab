# A fluidswarm run as containers: one zenoh router, the field service, the orchestrator
# (physics, faults, run record) and anonymous robot replicas that get their slot from
# the orchestrator when they join. One image for every role (docker/Dockerfile), built
# locally: nothing is ever pulled. `fluidswarm deploy` drives this file; by hand:
#
#   FS_SCENARIO_DIR=$PWD/scenarios FS_SCENARIO=fig3_circle_obstacle.toml FS_ROBOTS=81 \
#   FS_CREDENTIALS=DIR FS_ARGS="--engine processes --connect tcp/router:7447 \
#     --external-robots --external-fieldsvc" \
#     docker-compose -f docker/compose.yaml -p fs1 up --scale agent=81 --abort-on-container-exit
#
# A controller that does not use the field (consensus, flocking, ...) needs no field
# service: add --scale fieldsvc=0 (`fluidswarm deploy` does).
#
# Environment (docs/deploy.md):
#   FS_IMAGE         image of every service (default fluidswarm:local)
#   FS_SCENARIO_DIR  host directory with the scenario, mounted read-only at /scenario in
#                    the field service, the orchestrator and the robots; a `file`
#                    controller goes beside the scenario (`file = "x.py"`: every robot
#                    loads /scenario/x.py and checks its sha256 against the orchestrator's)
#   FS_SCENARIO      scenario file name inside it
#   FS_ROBOTS        robots the orchestrator waits for (scale `agent` to the same number)
#   FS_RUN           run name: the zenoh keys fluidswarm/FS_RUN/... (default: fluidswarm)
#   FS_ARGS          the orchestrator's engine options, more `fluidswarm run` options
#                    after them (split on spaces; required): `fluidswarm deploy` makes them
#                    with orchestrator/engine_factory.py EngineSpec(...).argv(); for lock-step
#                    "--engine processes --connect tcp/router:7447 --external-robots
#                    --external-fieldsvc", for real time with "--realtime --time-scale S"
#   FS_CREDENTIALS   host directory from docker/make-credentials.sh: users.txt for the
#                    router, {orchestrator,fieldsvc,robot}.env for the clients (required:
#                    the router authenticates every session and enforces the run's ACL)
# The run record goes to the volume `record` (/record/run in the orchestrator).

x-role: &role
  image: ${FS_IMAGE:-fluidswarm:local}
  pull_policy: never
  init: true # a real PID 1: SIGTERM from `down` reaches fluidswarm at once
  restart: "no"
  labels:
    org.fluidswarm.run: ${FS_RUN:-fluidswarm}

services:
  router:
    <<: *role
    volumes:
      - ${FS_CREDENTIALS:?set FS_CREDENTIALS (docker/make-credentials.sh DIR)}/users.txt:/creds/users.txt:ro
    command:
      - router
      - --listen
      - tcp/0.0.0.0:7447
      - --users
      - /creds/users.txt
      - --acl
      - ${FS_RUN:-fluidswarm}

  fieldsvc:
    <<: *role
    depends_on: [router]
    env_file: ${FS_CREDENTIALS:?set FS_CREDENTIALS}/fieldsvc.env
    volumes:
      - ${FS_SCENARIO_DIR:?set FS_SCENARIO_DIR}:/scenario:ro
    command:
      - fieldsvc
      - /scenario/${FS_SCENARIO:?set FS_SCENARIO}
      - --connect
      - tcp/router:7447
      - --run
      - ${FS_RUN:-fluidswarm}
      - --spin-us
      - "0"

  orchestrator:
    <<: *role
    depends_on: [router]
    env_file: ${FS_CREDENTIALS:?set FS_CREDENTIALS}/orchestrator.env
    volumes:
      - ${FS_SCENARIO_DIR:?set FS_SCENARIO_DIR}:/scenario:ro
      - record:/record
    entrypoint: ["sh", "-c", "exec fluidswarm \"$$@\" $$FS_ARGS", "fluidswarm"]
    environment:
      FS_ARGS: "${FS_ARGS:?set FS_ARGS to the orchestrator's engine options (docs/deploy.md)}"
    command:
      - run
      - /scenario/${FS_SCENARIO:?set FS_SCENARIO}
      - --out
      - /record/run
      - --set
      - swarm.count=${FS_ROBOTS:-81}
      - --set
      - name=${FS_RUN:-fluidswarm}

  agent:
    <<: *role
    depends_on: [router]
    env_file: ${FS_CREDENTIALS:?set FS_CREDENTIALS}/robot.env
    volumes: # a file controller's copy beside the scenario, at the path it is told
      - ${FS_SCENARIO_DIR:?set FS_SCENARIO_DIR}:/scenario:ro
    command: ["agent", "--connect", "tcp/router:7447", "--run", "${FS_RUN:-fluidswarm}"]

volumes:
  record:
    labels:
      org.fluidswarm.run: ${FS_RUN:-fluidswarm}
