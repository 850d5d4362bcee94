# br2lab on the simulated rig, deployed as in the lab: the service talks ZeroMQ to a bridge
# process (here the sim backend; on the rig, br2bridge on the myRIO).
#
#   BR2LAB_TOKEN=choose-one docker compose up     UI and API on http://127.0.0.1:8000
#   docker compose --profile myrio up service-myrio   the real arm (see below)
#
# Without BR2LAB_TOKEN the service makes one and prints it: `docker compose logs service`.

services:
  bridge:
    build: .
    # The bridge as deployed on the myRIO: its own package only, nothing of br2lab on the path.
    working_dir: /app/hardware
    environment:
      PYTHONPATH: /app/hardware
    command: ["python", "-m", "br2bridge", "--backend", "sim", "--zmq", "tcp://0.0.0.0:5555",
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
    command: ["br2lab", "serve", "--rig", "/app/rigs/compose-sim.toml", "--host", "0.0.0.0",
              "--port", "8000"]
    environment:
      BR2LAB_TOKEN: ${BR2LAB_TOKEN:-}
      BR2LAB_DATA_DIR: /data
      BR2LAB_CACHE_DIR: /data/cache
    volumes:
      - runs:/data
    ports:
      - "127.0.0.1:8000:8000"   # loopback only: the token guards the arm, the firewall the rest
    depends_on:
      bridge:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/health', timeout=2)"]
      interval: 10s
      timeout: 3s
      retries: 12

  # The real myRIO: the bridge runs on the myRIO itself (hardware/README.md), so only the
  # service runs here, with the lab's rig file (its endpoint is the myRIO's USB-LAN address and
  # its digitizer a MicroScribe on a serial port passed through below).
  service-myrio:
    profiles: ["myrio"]
    build: .
    command: ["br2lab", "serve", "--rig", "/app/rigs/myrio-zmq.toml", "--host", "0.0.0.0",
              "--port", "8000"]
    environment:
      BR2LAB_TOKEN: ${BR2LAB_TOKEN:-}
      BR2LAB_DATA_DIR: /data
      BR2LAB_CACHE_DIR: /data/cache
    volumes:
      - runs:/data
    ports:
      - "127.0.0.1:8000:8000"
    # devices:
    #   - "/dev/ttyUSB0:/dev/ttyUSB0"   # the MicroScribe
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/health', timeout=2)"]
      interval: 10s
      timeout: 3s
      retries: 12

volumes:
  runs:
