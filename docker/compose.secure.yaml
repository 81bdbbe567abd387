# The secured swarm: mutual TLS and access control. The environment is the router, listening on
# tls/; each agent is a client holding its own certificate and connects to it alone. No
# certificate from the swarm's authority, no link.
#
# First the credentials, one volume per participant (docker/ci.sh does exactly this). The
# authority (its secret ca.key) stays in brnes-ca, which no swarm container mounts:
#
#   docker build -f docker/Dockerfile -t brnes .
#   docker run --rm -v brnes-ca:/ca -v brnes-env:/own brnes creds /ca/authority --new --name env --out /own/creds
#   for k in 0 1 2 3 4; do
#     docker run --rm -v brnes-ca:/ca -v brnes-agent-$k:/own brnes creds /ca/authority --id $k --out /own/creds
#   done
#   docker compose -f docker/compose.secure.yaml up
#
# The run folder appears in ./runs/demo-secure; BRNES_EPISODES and BRNES_RUNS as in compose.yaml.
x-agent: &agent
  image: brnes
  depends_on: [env]
  restart: on-failure

services:
  env:
    image: brnes
    volumes: ["${BRNES_RUNS:-../runs}:/runs", "brnes-env:/own:ro"]
    command: ["env", "--swarm", "demo", "--creds", "/own/creds", "--listen", "tls/0.0.0.0:7447",
              "--scale", "small", "--framework", "brnes", "--attackers", "0.4", "--episodes", "${BRNES_EPISODES:-200}",
              "--seed", "1", "--out", "/runs/demo-secure", "--step-timeout", "5"]
  agent-0:
    <<: *agent
    volumes: ["${BRNES_RUNS:-../runs}:/runs", "brnes-agent-0:/own:ro"]
    command: ["agent", "--id", "0", "--swarm", "demo", "--creds", "/own/creds", "--connect", "tls/env:7447",
              "--checkpoint-dir", "/runs/demo-secure/agents"]
  agent-1:
    <<: *agent
    volumes: ["${BRNES_RUNS:-../runs}:/runs", "brnes-agent-1:/own:ro"]
    command: ["agent", "--id", "1", "--swarm", "demo", "--creds", "/own/creds", "--connect", "tls/env:7447",
              "--checkpoint-dir", "/runs/demo-secure/agents"]
  agent-2:
    <<: *agent
    volumes: ["${BRNES_RUNS:-../runs}:/runs", "brnes-agent-2:/own:ro"]
    command: ["agent", "--id", "2", "--swarm", "demo", "--creds", "/own/creds", "--connect", "tls/env:7447",
              "--checkpoint-dir", "/runs/demo-secure/agents"]
  agent-3:
    <<: *agent
    volumes: ["${BRNES_RUNS:-../runs}:/runs", "brnes-agent-3:/own:ro"]
    command: ["agent", "--id", "3", "--swarm", "demo", "--creds", "/own/creds", "--connect", "tls/env:7447",
              "--checkpoint-dir", "/runs/demo-secure/agents"]
  agent-4:
    <<: *agent
    volumes: ["${BRNES_RUNS:-../runs}:/runs", "brnes-agent-4:/own:ro"]
    command: ["agent", "--id", "4", "--swarm", "demo", "--creds", "/own/creds", "--connect", "tls/env:7447",
              "--checkpoint-dir", "/runs/demo-secure/agents"]

volumes:
  brnes-env:
    external: true
  brnes-agent-0:
    external: true
  brnes-agent-1:
    external: true
  brnes-agent-2:
    external: true
  brnes-agent-3:
    external: true
  brnes-agent-4:
    external: true
