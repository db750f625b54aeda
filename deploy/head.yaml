# The default head: router, plant, vision and the four learning joint controllers, each
# its own process. `escher up deploy/head.yaml` runs it live (realtime clock, a light
# moving smoothly); add `--profile record` to record everything to recordings/.
#
#   ESCHER_PORT   router port (default 7447)      ESCHER_HEAD   head name (default head)
#   ESCHER_CLOCK  realtime | lockstep             ESCHER_FEL_MODE  FEL mode (default adaptive)
#   ESCHER_STIMULUS  smooth_light | fixed_light
name: escher-head

x-escher:
  connect: ["tcp/127.0.0.1:${ESCHER_PORT:-7447}"]

x-service: &service
  image: escher:latest
  build: { context: .., dockerfile: deploy/Dockerfile }
  network_mode: host
  environment: &environment
    ESCHER_CONNECT: tcp/127.0.0.1:${ESCHER_PORT:-7447}
    ESCHER_HEAD: ${ESCHER_HEAD:-head}
  depends_on:
    router: { condition: service_healthy }
  restart: on-failure

services:
  router:
    image: escher:latest
    build: { context: .., dockerfile: deploy/Dockerfile }
    network_mode: host
    command: escher router --listen tcp/127.0.0.1:${ESCHER_PORT:-7447} --head ${ESCHER_HEAD:-head}
    restart: on-failure
    healthcheck:
      test: ["CMD", "escher", "health", "escher/${ESCHER_HEAD:-head}/alive/router",
             "--connect", "tcp/127.0.0.1:${ESCHER_PORT:-7447}"]
      interval: 1s
      retries: 30

  plant:
    <<: *service
    command: >-
      escher run plant --clock ${ESCHER_CLOCK:-realtime} --stimulus ${ESCHER_STIMULUS:-smooth_light}
      --participants 4
    depends_on:
      router: { condition: service_healthy }
      fel-pan: { condition: service_healthy }
      fel-tilt: { condition: service_healthy }
      fel-vergence_left: { condition: service_healthy }
      fel-vergence_right: { condition: service_healthy }

  vision:
    <<: *service
    command: escher run vision

  fel-pan:
    <<: *service
    command: escher run fel --joint pan --mode ${ESCHER_FEL_MODE:-adaptive}

  fel-tilt:
    <<: *service
    command: escher run fel --joint tilt --mode ${ESCHER_FEL_MODE:-adaptive}

  fel-vergence_left:
    <<: *service
    command: escher run fel --joint vergence_left --mode ${ESCHER_FEL_MODE:-adaptive}

  fel-vergence_right:
    <<: *service
    command: escher run fel --joint vergence_right --mode ${ESCHER_FEL_MODE:-adaptive}

  recorder:
    <<: *service
    profiles: [record]
    command: escher run recorder -o ../recordings/head.mcap --max-seconds 300
