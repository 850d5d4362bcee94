# br2lab on the simulated rig, deployed as in the lab: the service talks ZeroMQ to a bridge
# process (here its simulated DAC; on the rig, br2bridge on the myRIO). One image for both,
# built from the wheel (Dockerfile).
#
#   BR2LAB_TOKEN=choose-one docker compose up          UI and API on http://127.0.0.1:8000
#   docker compose --profile myrio up service-myrio    the real arm (see below)
#
# Without BR2LAB_TOKEN the service makes one, keeps it in the volume and prints it:
# `docker compose logs service`. tests/deploy/test_compose.py validates this file against the
# Compose Specification and starts its two services as plain processes.

services:
  bridge:
    build: .
    # the bridge program the myRIO runs (hardware/README.md), with its simulated DAC
    command: ["br2bridge", "--backend", "sim", "--zmq", "tcp://0.0.0.0:5555",
              "--heartbeat-timeout", "1.0"]
    expose:
      - "5555"
    healthcheck:
      test: ["CMD", "python", "-c", "import socket; socket.create_connection(('127.0.0.1', 5555), 2)"]
      interval: 5s
      timeout: 3s
      retries: 10

  service:
    build: .
    # the shipped rig file compose-sim: the bridge above, at tcp://bridge:5555
    command: ["br2lab", "serve", "--rig", "compose-sim", "--host", "0.0.0.0", "--port", "8000"]
    environment:
      BR2LAB_TOKEN: ${BR2LAB_TOKEN:-}
    volumes:
      - runs:/data              # the image's data folder: run store, token, fitted models
    ports:
      - "127.0.0.1:8000:8000"   # loopback only: the token guards the arm, the firewall the rest
    depends_on:
      bridge:
        condition: service_healthy
    # health: the image's HEALTHCHECK (GET /health)

  # The real myRIO: the bridge runs on the myRIO itself (hardware/README.md), so only the
  # service runs here, with the lab's rig file from this folder (its endpoint is the myRIO's
  # USB-LAN address, its digitizer a MicroScribe on a serial port passed through below).
  service-myrio:
    profiles: ["myrio"]
    build: .
    command: ["br2lab", "serve", "--rig", "/etc/br2lab/rig.toml", "--host", "0.0.0.0",
              "--port", "8000"]
    environment:
      BR2LAB_TOKEN: ${BR2LAB_TOKEN:-}
    volumes:
      - runs:/data
      - ./rigs/myrio-zmq.toml:/etc/br2lab/rig.toml:ro
    ports:
      - "127.0.0.1:8000:8000"
    # devices:
    #   - "/dev/ttyUSB0:/dev/ttyUSB0"   # the MicroScribe

volumes:
  runs:
