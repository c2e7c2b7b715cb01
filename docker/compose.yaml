# hydroarm with an eclipse/zenoh router and the simulated controller as its own service.
#   docker compose -f docker/compose.yaml up --build
# Console: http://localhost:8000/ . Untested here: no Docker engine on the dev machines.
services:
  zenoh:
    image: eclipse/zenoh:latest
    restart: unless-stopped
    ports:
      - "127.0.0.1:7447:7447"

  sim:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    command: ["sim", "--robot", "hrm7", "--zenoh-connect", "tcp/zenoh:7447"]
    depends_on:
      - zenoh
    restart: unless-stopped

  dashboard:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    command: ["serve", "--robot", "hrm7", "--no-sim", "--host", "0.0.0.0",
              "--zenoh-listen", "tcp/0.0.0.0:7448", "--zenoh-connect", "tcp/zenoh:7447",
              "--viser-port", "8080"]
    depends_on:
      - zenoh
      - sim
    ports:
      - "127.0.0.1:8000:8000"
      - "127.0.0.1:8080:8080"
    restart: unless-stopped
