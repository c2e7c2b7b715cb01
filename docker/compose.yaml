# hydroarm across a router, as tests/test_deploy.py runs it on loopback: a Zenoh router with
# mutual TLS and the access-control policy of deploy/router.json5, the simulated controller
# (a client of the router) and the dashboard (a peer of the router). Every service mounts the
# CA certificate and only its own key pair, made beforehand with
#   deploy/make-certs.sh        (writes deploy/certs/; the keys must be readable by uid 10001)
# then
#   docker compose -f docker/compose.yaml up --build
# Console: http://127.0.0.1:8000/ . Validated with `docker-compose config` and the Dockerfile
# linted by hadolint in the tests; never run here (no Docker engine on the development machines).
x-image: &image
  build:
    context: ..
    dockerfile: docker/Dockerfile
  image: hydroarm:latest
  restart: unless-stopped

services:
  router:
    <<: *image
    command: ["router", "--zenoh-config", "deploy/router.json5",
              "--zenoh-listen", "tls/0.0.0.0:7447"]
    volumes:
      - ../deploy/certs/ca.pem:/app/certs/ca.pem:ro
      - ../deploy/certs/router.pem:/app/certs/router.pem:ro
      - ../deploy/certs/router.key:/app/certs/router.key:ro
    ports:
      - "7447:7447"  # the one port other sites dial (TLS, client certificates required)

  controller:
    <<: *image
    command: ["sim", "--robot", "hrm7", "--zenoh-config", "deploy/controller.json5",
              "--zenoh-connect", "tls/router:7447"]
    volumes:
      - ../deploy/certs/ca.pem:/app/certs/ca.pem:ro
      - ../deploy/certs/controller.pem:/app/certs/controller.pem:ro
      - ../deploy/certs/controller.key:/app/certs/controller.key:ro
    depends_on:
      - router

  dashboard:
    <<: *image
    command: ["serve", "--robot", "hrm7", "--no-sim", "--host", "0.0.0.0",
              "--viser-port", "8080", "--zenoh-config", "deploy/dashboard.json5",
              "--zenoh-listen", "tls/127.0.0.1:7448", "--zenoh-connect", "tls/router:7447"]
    volumes:
      - ../deploy/certs/ca.pem:/app/certs/ca.pem:ro
      - ../deploy/certs/dashboard.pem:/app/certs/dashboard.pem:ro
      - ../deploy/certs/dashboard.key:/app/certs/dashboard.key:ro
    ports:
      - "127.0.0.1:8000:8000"
      - "127.0.0.1:8080:8080"
    depends_on:
      - router
      - controller
