# The default head, secured: every link is TLS with certificates on both ends, every
# session logs in with its own user name and password, bound to its own certificate, and
# the router's access control (default deny) lets each service write only its own keys:
# joint j's controller its commands, the plant its keys and the clock, vision its
# observations, memory its prototypes, each service its own tokens and config queryables;
# everyone may read. Make the material first,
# in a folder outside the repository, then start the stack with it:
#
#   escher certs ~/.escher-secrets            # add --host NAME for names clients dial
#   ESCHER_SECRETS=~/.escher-secrets escher up deploy/secure.yaml
#
# Inspection tools log in as "operator", which may read everything and command nothing:
#   escher topics --connect tls/localhost:7447 --zenoh-config ~/.escher-secrets/operator.json5
#
#   ESCHER_SECRETS  folder written by `escher certs` (required)
#   ESCHER_PORT     router port (default 7447)      ESCHER_HEAD   head name (default head)
#   ESCHER_CLOCK    realtime | lockstep             ESCHER_FEL_MODE  FEL mode (default adaptive)
#   ESCHER_STIMULUS smooth_light | fixed_light
name: escher-secure

x-escher:
  connect: ["tls/localhost:${ESCHER_PORT:-7447}"]
  zenoh_config: ${ESCHER_SECRETS:?run `escher certs DIR` and set ESCHER_SECRETS=DIR}/launcher.json5

x-service: &service
  image: escher:latest
  build: { context: .., dockerfile: deploy/Dockerfile }
  network_mode: host
  restart: on-failure
  depends_on:
    router: { condition: service_healthy }

x-env: &env
  ESCHER_CONNECT: tls/localhost:${ESCHER_PORT:-7447}
  ESCHER_HEAD: ${ESCHER_HEAD:-head}

services:
  router:
    image: escher:latest
    build: { context: .., dockerfile: deploy/Dockerfile }
    network_mode: host
    command: >-
      escher router --zenoh-config ${ESCHER_SECRETS}/router.json5
      --listen tls/localhost:${ESCHER_PORT:-7447} --head ${ESCHER_HEAD:-head}
    restart: on-failure

  plant:
    <<: *service
    command: >-
      escher run plant --clock ${ESCHER_CLOCK:-realtime} --stimulus ${ESCHER_STIMULUS:-smooth_light}
      --participants ${ESCHER_PARTICIPANTS:-4}
    environment:
      <<: *env
      ESCHER_ZENOH_CONFIG: ${ESCHER_SECRETS}/plant.json5

  vision:
    <<: *service
    command: escher run vision
    environment:
      <<: *env
      ESCHER_ZENOH_CONFIG: ${ESCHER_SECRETS}/vision.json5

  fel-pan:
    <<: *service
    command: escher run fel --joint pan --mode ${ESCHER_FEL_MODE:-adaptive}
    environment:
      <<: *env
      ESCHER_ZENOH_CONFIG: ${ESCHER_SECRETS}/fel-pan.json5

  fel-tilt:
    <<: *service
    command: escher run fel --joint tilt --mode ${ESCHER_FEL_MODE:-adaptive}
    environment:
      <<: *env
      ESCHER_ZENOH_CONFIG: ${ESCHER_SECRETS}/fel-tilt.json5

  fel-vergence_left:
    <<: *service
    command: escher run fel --joint vergence_left --mode ${ESCHER_FEL_MODE:-adaptive}
    environment:
      <<: *env
      ESCHER_ZENOH_CONFIG: ${ESCHER_SECRETS}/fel-vergence_left.json5

  fel-vergence_right:
    <<: *service
    command: escher run fel --joint vergence_right --mode ${ESCHER_FEL_MODE:-adaptive}
    environment:
      <<: *env
      ESCHER_ZENOH_CONFIG: ${ESCHER_SECRETS}/fel-vergence_right.json5

  recorder:
    <<: *service
    profiles: [record]
    command: escher run recorder -o ../recordings/secure.mcap --max-seconds 300
    environment:
      <<: *env
      ESCHER_ZENOH_CONFIG: ${ESCHER_SECRETS}/recorder.json5
