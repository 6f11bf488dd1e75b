# The swarm across containers (or machines): one Zenoh router, the target, the recorder and
# the agents, each its own container running its console script, all meeting at the router.
# On one machine `cgvf up` does the same without Docker. Across machines, run a router per
# machine and connect them (`cgvf router --listen tcp/0.0.0.0:7447 --connect tcp/<other>:7447`),
# and keep the clocks synchronised (chrony/PTP): agents age neighbours' messages by their stamps.
#
# EPOCH is swarm time 0 for every process (seconds since 1970), e.g.
#   EPOCH=$(python3 -c 'import time; print(time.time() + 20)') docker compose up
# Only robots 0-2 are listed; add agent services for the others of the scenario (or use
# `docker compose up --scale` with a wrapper that derives the id), e.g. for the paper's 22.
x-common: &common
  build: .
  image: cgvf-swarm
  volumes:
    - ./runs:/opt/cgvf-swarm/runs
  depends_on: [router]

services:
  router:
    build: .
    image: cgvf-swarm
    command: ["cgvf", "router", "--listen", "tcp/0.0.0.0:7447"]
    ports: ["7447:7447"]

  target:
    <<: *common
    command: ["cgvf-target", "--scenario", "scenarios/paper-torus.toml", "--epoch", "${EPOCH}",
              "--connect", "tcp/router:7447", "--connect-timeout-s", "10"]

  recorder:
    <<: *common
    command: ["cgvf-recorder", "--scenario", "scenarios/paper-torus.toml", "--epoch", "${EPOCH}",
              "--connect", "tcp/router:7447", "--connect-timeout-s", "10", "--out", "runs/compose"]

  agent-0:
    <<: *common
    command: ["cgvf-agent", "--scenario", "scenarios/paper-torus.toml", "--id", "0", "--epoch", "${EPOCH}",
              "--connect", "tcp/router:7447", "--connect-timeout-s", "10"]
  agent-1:
    <<: *common
    command: ["cgvf-agent", "--scenario", "scenarios/paper-torus.toml", "--id", "1", "--epoch", "${EPOCH}",
              "--connect", "tcp/router:7447", "--connect-timeout-s", "10"]
  agent-2:
    <<: *common
    command: ["cgvf-agent", "--scenario", "scenarios/paper-torus.toml", "--id", "2", "--epoch", "${EPOCH}",
              "--connect", "tcp/router:7447", "--connect-timeout-s", "10"]
