# The demo stack: an embedded router, a toy lockstep plant and four toy joint
# controllers. It starts, exchanges typed messages over Zenoh for 90 frames, and stops
# by itself (escher demo = escher up deploy/demo.yaml --exit-code-from demo-plant).
#
# ESCHER_PORT and ESCHER_HEAD give a run its own port and key namespace, so several
# runs (tests) share a machine without crosstalk. The file is valid Compose: the image
# built from deploy/Dockerfile runs the same commands under docker compose.
name: escher-demo

x-escher:
  connect: ["tcp/127.0.0.1:${ESCHER_PORT:-7447}"]

x-service: &service
  image: escher:latest
  build: { context: .., dockerfile: deploy/Dockerfile }
  network_mode: host
  environment:
    ESCHER_CONNECT: tcp/127.0.0.1:${ESCHER_PORT:-7447}
    ESCHER_HEAD: ${ESCHER_HEAD:-demo}
  depends_on:
    router: { condition: service_healthy }
  restart: on-failure

services:
  router:
    image: escher:latest
    build: { context: .., dockerfile: deploy/Dockerfile }
    network_mode: host
    command: escher router --listen tcp/127.0.0.1:${ESCHER_PORT:-7447} --head ${ESCHER_HEAD:-demo}
    healthcheck:
      test: ["CMD", "escher", "health", "escher/${ESCHER_HEAD:-demo}/alive/router",
             "--connect", "tcp/127.0.0.1:${ESCHER_PORT:-7447}"]
      interval: 1s
      retries: 30

  demo-plant:
    <<: *service
    command: escher run demo-plant --frames 90
    restart: "no"
    depends_on:
      router: { condition: service_healthy }

  demo-controller-pan:
    <<: *service
    command: escher run demo-controller --joint pan

  demo-controller-tilt:
    <<: *service
    command: escher run demo-controller --joint tilt

  demo-controller-vergence_left:
    <<: *service
    command: escher run demo-controller --joint vergence_left

  demo-controller-vergence_right:
    <<: *service
    command: escher run demo-controller --joint vergence_right
