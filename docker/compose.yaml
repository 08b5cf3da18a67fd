# One lockstep run of agentcomm, one container per role, on one network (docs/docker.md).
#
#   docker compose -f docker/compose.yaml up --build --abort-on-container-exit \
#       --exit-code-from environment
#   TASK=cp METHOD=resilient LOSS=0.4 EPISODES=30 docker compose -f docker/compose.yaml up ...
#
# Every knob is an environment variable with a default (or put them in docker/.env):
#   RUN          run id shared by every role (Zenoh key chunk)           default: compose
#   TASK         cp | nav | search | all                                 default: nav
#   METHOD       no-comm | full | compressed | event | resilient | all   default: full
#   EPISODES     episodes per condition                                  default: 30
#   SEED         episode e uses seed SEED + e                            default: 42
#   CONCURRENCY  episodes in flight at once (results do not change)      default: 4
#   TIMEOUT      longest wait for any one thing, seconds                 default: 60
#   LATENCY_MS LOSS BANDWIDTH ASYNC_STEPS STALE_STEPS CONFLICT STEP_MS
#                the impairments, given to the proxy only               default: clean
#   ZENOH_PROTO  tcp | tls: the protocol of the router's endpoint        default: tcp
#   ZENOH_CONFIG a JSON5 Zenoh config inside the containers                 default: none
#   INSECURE     1: the roles run without a run key (unauthenticated; the compose network
#                is private to this project); docker/compose.tls.yaml secures the run with
#                a directory of `agentcomm security init` (docs/security.md)  default: 1
#
# The roles find each other through the router (explicit endpoints, multicast scouting off).
# The run uses four agents: one service per agent id (agent-0 .. agent-3).

name: agentcomm

x-role: &role
  image: agentcomm:latest
  build:
    context: ..
    dockerfile: docker/Dockerfile
  networks: [agentcomm]
  environment:
    AGENTCOMM_ZENOH_CONFIG: ${ZENOH_CONFIG:-}
    AGENTCOMM_INSECURE: ${INSECURE:-1}
  depends_on:
    router:
      condition: service_healthy
  restart: "no"

services:
  router:
    image: agentcomm:latest
    build:
      context: ..
      dockerfile: docker/Dockerfile
    networks: [agentcomm]
    environment:
      AGENTCOMM_ZENOH_CONFIG: ${ZENOH_CONFIG:-}
    command: ["router", "--listen", "${ZENOH_PROTO:-tcp}/0.0.0.0:7447"]
    healthcheck:
      test: ["CMD", "python", "-c",
             "import socket; socket.create_connection(('127.0.0.1', 7447), 2).close()"]
      interval: 2s
      timeout: 3s
      retries: 15
      start_period: 2s

  proxy:
    <<: *role
    command: ["proxy", "--run", "${RUN:-compose}", "--connect", "${ZENOH_PROTO:-tcp}/router:7447",
              "--timeout", "${TIMEOUT:-60}",
              "--latency-ms", "${LATENCY_MS:-0}", "--loss", "${LOSS:-0}",
              "--bandwidth", "${BANDWIDTH:-0}", "--async-steps", "${ASYNC_STEPS:-0}",
              "--stale-steps", "${STALE_STEPS:-0}", "--conflict", "${CONFLICT:-0}",
              "--step-ms", "${STEP_MS:-40}",
              "--record", "/data/${RUN:-compose}.mcap"]
    volumes:
      - recordings:/data

  environment:
    <<: *role
    command: ["env", "--run", "${RUN:-compose}", "--connect", "${ZENOH_PROTO:-tcp}/router:7447",
              "--timeout", "${TIMEOUT:-60}",
              "--task", "${TASK:-nav}", "--method", "${METHOD:-full}",
              "--episodes", "${EPISODES:-30}", "--seed", "${SEED:-42}", "--agents", "4",
              "--concurrency", "${CONCURRENCY:-4}"]

  coordinator:
    <<: *role
    command: ["coordinator", "--run", "${RUN:-compose}", "--connect", "${ZENOH_PROTO:-tcp}/router:7447",
              "--timeout", "${TIMEOUT:-60}"]

  agent-0:
    <<: *role
    command: ["agent", "--id", "0", "--run", "${RUN:-compose}", "--connect", "${ZENOH_PROTO:-tcp}/router:7447",
              "--timeout", "${TIMEOUT:-60}"]

  agent-1:
    <<: *role
    command: ["agent", "--id", "1", "--run", "${RUN:-compose}", "--connect", "${ZENOH_PROTO:-tcp}/router:7447",
              "--timeout", "${TIMEOUT:-60}"]

  agent-2:
    <<: *role
    command: ["agent", "--id", "2", "--run", "${RUN:-compose}", "--connect", "${ZENOH_PROTO:-tcp}/router:7447",
              "--timeout", "${TIMEOUT:-60}"]

  agent-3:
    <<: *role
    command: ["agent", "--id", "3", "--run", "${RUN:-compose}", "--connect", "${ZENOH_PROTO:-tcp}/router:7447",
              "--timeout", "${TIMEOUT:-60}"]

networks:
  agentcomm: {}

volumes:
  recordings: {}
