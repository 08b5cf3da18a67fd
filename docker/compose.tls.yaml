# Override for docker/compose.yaml: a secured run with a directory of `agentcomm security init`
# (docs/security.md) mounted read-only at /config in every service, each role with its own
# certificate, user, Zenoh config and run key (found beside its config):
#
#   agentcomm security init docker/secure --agents 4 --host router
#   ZENOH_PROTO=tls docker compose -f docker/compose.yaml -f docker/compose.tls.yaml \
#       up --build --abort-on-container-exit --exit-code-from environment
#
# `--host router`: the router's certificate must name the service the others connect to.

x-secure: &secure
  volumes:
    - ${SECURE_DIR:-./secure}:/config:ro

services:
  router:
    <<: *secure
    environment:
      AGENTCOMM_ZENOH_CONFIG: /config/router.json5
  proxy:
    volumes:
      - ${SECURE_DIR:-./secure}:/config:ro
      - recordings:/data
    environment:
      AGENTCOMM_ZENOH_CONFIG: /config/proxy.json5
      AGENTCOMM_INSECURE: "0"
  environment:
    <<: *secure
    environment:
      AGENTCOMM_ZENOH_CONFIG: /config/env.json5
      AGENTCOMM_INSECURE: "0"
  coordinator:
    <<: *secure
    environment:
      AGENTCOMM_ZENOH_CONFIG: /config/coordinator.json5
      AGENTCOMM_INSECURE: "0"
  agent-0:
    <<: *secure
    environment:
      AGENTCOMM_ZENOH_CONFIG: /config/agent-0.json5
      AGENTCOMM_INSECURE: "0"
  agent-1:
    <<: *secure
    environment:
      AGENTCOMM_ZENOH_CONFIG: /config/agent-1.json5
      AGENTCOMM_INSECURE: "0"
  agent-2:
    <<: *secure
    environment:
      AGENTCOMM_ZENOH_CONFIG: /config/agent-2.json5
      AGENTCOMM_INSECURE: "0"
  agent-3:
    <<: *secure
    environment:
      AGENTCOMM_ZENOH_CONFIG: /config/agent-3.json5
      AGENTCOMM_INSECURE: "0"
