# A router, an environment and five agents (the paper's small scale) as separate containers.
# Docker networks have no multicast, so every endpoint is explicit tcp; everything connects
# to the router, which forwards between containers.
#
#   docker build -f docker/Dockerfile -t brnes .
#   docker compose -f docker/compose.yaml up
#
# The run folder appears in ./runs/demo on the host. Scale up by adding agent services
# (ids 0..N-1) and passing --scale/--agents to the environment to match. Two variables, for
# a short run elsewhere (docker/ci.sh sets both):
#   BRNES_EPISODES (default 200)  the run's episodes
#   BRNES_RUNS (default ../runs)  the host folder mounted at /runs, where demo/ is written
# A secured variant (mutual TLS, the environment as router): compose.secure.yaml.
x-agent: &agent
  image: brnes
  depends_on: [env]
  restart: on-failure
  volumes: ["${BRNES_RUNS:-../runs}:/runs"]

services:
  router:
    image: brnes
    command: ["router", "--listen", "tcp/0.0.0.0:7447"]

  env:
    image: brnes
    depends_on: [router]
    volumes: ["${BRNES_RUNS:-../runs}:/runs"]
    command: ["env", "--swarm", "demo", "--connect", "tcp/router:7447", "--listen", "tcp/0.0.0.0:7448",
              "--scale", "small", "--framework", "brnes", "--attackers", "0.4", "--episodes", "${BRNES_EPISODES:-200}",
              "--seed", "1", "--out", "/runs/demo", "--step-timeout", "5"]

  agent-0:
    <<: *agent
    command: ["agent", "--id", "0", "--swarm", "demo", "--connect", "tcp/router:7447", "--listen", "tcp/0.0.0.0:7449",
              "--checkpoint-dir", "/runs/demo/agents"]
  agent-1:
    <<: *agent
    command: ["agent", "--id", "1", "--swarm", "demo", "--connect", "tcp/router:7447", "--listen", "tcp/0.0.0.0:7449",
              "--checkpoint-dir", "/runs/demo/agents"]
  agent-2:
    <<: *agent
    command: ["agent", "--id", "2", "--swarm", "demo", "--connect", "tcp/router:7447", "--listen", "tcp/0.0.0.0:7449",
              "--checkpoint-dir", "/runs/demo/agents"]
  agent-3:
    <<: *agent
    command: ["agent", "--id", "3", "--swarm", "demo", "--connect", "tcp/router:7447", "--listen", "tcp/0.0.0.0:7449",
              "--checkpoint-dir", "/runs/demo/agents"]
  agent-4:
    <<: *agent
    command: ["agent", "--id", "4", "--swarm", "demo", "--connect", "tcp/router:7447", "--listen", "tcp/0.0.0.0:7449",
              "--checkpoint-dir", "/runs/demo/agents"]

  # Attach the live view from the host:  brnes watch --swarm demo --connect tcp/127.0.0.1:7447
  # (publish the router's port with `ports: ["7447:7447"]` first).
