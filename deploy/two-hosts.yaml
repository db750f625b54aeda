# The head on two machines, as ESCHeR split its work between the servo computer and a
# workstation: the router, plant and vision on "robot"; the four joint controllers and the
# memory on "workstation". Start each host with one command, the robot first or second:
#
#   robot$        escher up deploy/two-hosts.yaml --host robot       --router tcp/ROBOT_IP:7447
#   workstation$  escher up deploy/two-hosts.yaml --host workstation --router tcp/ROBOT_IP:7447
#
# ROBOT_IP is an address of the robot that the workstation can reach; the router listens
# on it. Each host's launcher waits for the other host's services through their liveliness
# tokens (the plant waits for its four controllers before the first lockstep frame), so
# the order does not matter. `escher down deploy/two-hosts.yaml --host NAME` stops a host.
# Without --host, the whole stack runs on one machine (the router then on loopback).
#
#   ESCHER_ROUTER  router endpoint (set by --router)  ESCHER_HEAD   head name (default head)
#   ESCHER_CLOCK   realtime | lockstep                ESCHER_FEL_MODE  FEL mode (default adaptive)
#   ESCHER_STIMULUS  smooth_light | fixed_light       ESCHER_SEED   scenario seed (default 0)
#   ESCHER_FRAMES  plant stops after this many frames (default: runs until stopped)
#   ESCHER_RECORDING  recorder output (profile record; default ../recordings/two-hosts.mcap)
#   ESCHER_IMAGE_EVERY  record every n-th camera frame (default 1)
#   ESCHER_SECRETS  this host's folder of `escher certs DIR --host ROBOT_IP --split
#                   deploy/two-hosts.yaml` (DIR/robot or DIR/workstation, copied to that
#                   host only): every link is then TLS with logins and access control
#                   (give --router tls/ROBOT_IP:7447), as in deploy/secure.yaml
name: escher-two-hosts

x-escher:
  connect: ["${ESCHER_ROUTER:-tcp/127.0.0.1:7447}"]
  zenoh_config: ${ESCHER_SECRETS:+${ESCHER_SECRETS}/launcher.json5}

x-service: &service
  image: escher:latest
  build: { context: .., dockerfile: deploy/Dockerfile }
  network_mode: host
  environment: &environment
    ESCHER_CONNECT: ${ESCHER_ROUTER:-tcp/127.0.0.1:7447}
    ESCHER_HEAD: ${ESCHER_HEAD:-head}
  restart: on-failure

x-controller: &controller
  <<: *service
  depends_on:
    router: { condition: service_healthy }

services:
  router:
    image: escher:latest
    build: { context: .., dockerfile: deploy/Dockerfile }
    network_mode: host
    command: >-
      escher router --listen ${ESCHER_ROUTER:-tcp/127.0.0.1:7447} --head ${ESCHER_HEAD:-head}
      ${ESCHER_SECRETS:+--zenoh-config ${ESCHER_SECRETS}/router.json5}
    restart: on-failure
    x-escher:
      host: robot

  plant:
    <<: *service
    environment:
      <<: *environment
      ESCHER_ZENOH_CONFIG: ${ESCHER_SECRETS:+${ESCHER_SECRETS}/plant.json5}
    command: >-
      escher run plant --clock ${ESCHER_CLOCK:-realtime} --stimulus ${ESCHER_STIMULUS:-smooth_light}
      --seed ${ESCHER_SEED:-0} --participants 4 --startup-timeout 600
      ${ESCHER_FRAMES:+--frames ${ESCHER_FRAMES}}
    depends_on:
      router: { condition: service_healthy }
      vision: { condition: service_healthy }
    x-escher:
      host: robot

  vision:
    <<: *service
    environment:
      <<: *environment
      ESCHER_ZENOH_CONFIG: ${ESCHER_SECRETS:+${ESCHER_SECRETS}/vision.json5}
    command: escher run vision
    depends_on:
      router: { condition: service_healthy }
    x-escher:
      host: robot

  recorder:
    <<: *service
    profiles: [record]
    environment:
      <<: *environment
      ESCHER_ZENOH_CONFIG: ${ESCHER_SECRETS:+${ESCHER_SECRETS}/recorder.json5}
    command: >-
      escher run recorder -o ${ESCHER_RECORDING:-../recordings/two-hosts.mcap} --max-seconds 300
      --image-every ${ESCHER_IMAGE_EVERY:-1}
    depends_on:
      router: { condition: service_healthy }
    x-escher:
      host: robot

  fel-pan:
    <<: *controller
    environment:
      <<: *environment
      ESCHER_ZENOH_CONFIG: ${ESCHER_SECRETS:+${ESCHER_SECRETS}/fel-pan.json5}
    command: escher run fel --joint pan --mode ${ESCHER_FEL_MODE:-adaptive}
    x-escher:
      host: workstation

  fel-tilt:
    <<: *controller
    environment:
      <<: *environment
      ESCHER_ZENOH_CONFIG: ${ESCHER_SECRETS:+${ESCHER_SECRETS}/fel-tilt.json5}
    command: escher run fel --joint tilt --mode ${ESCHER_FEL_MODE:-adaptive}
    x-escher:
      host: workstation

  fel-vergence_left:
    <<: *controller
    environment:
      <<: *environment
      ESCHER_ZENOH_CONFIG: ${ESCHER_SECRETS:+${ESCHER_SECRETS}/fel-vergence_left.json5}
    command: escher run fel --joint vergence_left --mode ${ESCHER_FEL_MODE:-adaptive}
    x-escher:
      host: workstation

  fel-vergence_right:
    <<: *controller
    environment:
      <<: *environment
      ESCHER_ZENOH_CONFIG: ${ESCHER_SECRETS:+${ESCHER_SECRETS}/fel-vergence_right.json5}
    command: escher run fel --joint vergence_right --mode ${ESCHER_FEL_MODE:-adaptive}
    x-escher:
      host: workstation

  memory:
    <<: *controller
    environment:
      <<: *environment
      ESCHER_ZENOH_CONFIG: ${ESCHER_SECRETS:+${ESCHER_SECRETS}/memory.json5}
    command: escher run memory
    x-escher:
      host: workstation
