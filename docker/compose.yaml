# streamprim on one tracker host: a Mosquitto broker and the live daemon, plus optional
# profiles for a simulated tracker and a terminal listener. Run from the repository root:
#
#   docker compose -f docker/compose.yaml up -d                      # broker + daemon on /dev/fastrak
#   docker compose -f docker/compose.yaml --profile listener run --rm listener
#   docker compose -f docker/compose.yaml --profile emulator up mosquitto emulator   # no hardware
#
# Environment (or a .env file beside this one): FASTRAK_DEVICE (host serial device,
# default /dev/fastrak, see drivers/udev/99-fastrak.rules), DIALOUT_GID (the host's dialout
# group id, default 20), TRACKER (tracker id, default arm1), MQTT_PORT (host port, 1883).
# docker/README.md explains each service.

name: streamprim

x-streamprim: &streamprim
  image: streamprim:latest
  build:
    context: ..
    dockerfile: docker/Dockerfile
  init: true
  restart: unless-stopped
  depends_on:
    mosquitto:
      condition: service_healthy

services:
  mosquitto:
    image: eclipse-mosquitto:2
    restart: unless-stopped
    ports:
      - "${MQTT_PORT:-1883}:1883"
    volumes:
      - ./mosquitto.conf:/mosquitto/config/mosquitto.conf:ro
      - mosquitto-data:/mosquitto/data
    healthcheck:
      test: ["CMD", "mosquitto_sub", "-h", "localhost", "-t", "$$SYS/broker/uptime", "-C", "1", "-W", "3"]
      interval: 10s
      timeout: 5s
      retries: 5
      start_period: 5s

  # The live daemon on the tracker's serial port.
  streamprim:
    <<: *streamprim
    command:
      - run
      - --port
      - /dev/fastrak
      - --broker
      - mqtt://mosquitto:1883
      - --tracker
      - ${TRACKER:-arm1}
    devices:
      - "${FASTRAK_DEVICE:-/dev/fastrak}:/dev/fastrak"
    group_add:
      - "${DIALOUT_GID:-20}"
    environment:
      STREAMPRIM_BROKER: mqtt://mosquitto:1883
      STREAMPRIM_TRACKER: ${TRACKER:-arm1}
    volumes:
      - streamprim-state:/var/lib/streamprim
    healthcheck:
      test: ["CMD", "streamprim", "-q", "health", "--broker", "mqtt://mosquitto:1883", "--tracker", "${TRACKER:-arm1}", "--timeout", "5"]
      interval: 30s
      timeout: 10s
      retries: 3
      start_period: 30s

  # No hardware: a simulated FASTRAK on a pseudo-terminal plays corpus movements into a
  # daemon in the same container (a pseudo-terminal cannot be shared between containers).
  emulator:
    <<: *streamprim
    profiles: [emulator]
    entrypoint: ["sh", "-c"]
    command:
      - >-
        streamprim emulate --loop --link /tmp/fastrak &
        while [ ! -e /tmp/fastrak ]; do sleep 0.2; done;
        exec streamprim run --port /tmp/fastrak --broker mqtt://mosquitto:1883 --tracker sim1
    healthcheck:
      test: ["CMD", "streamprim", "-q", "health", "--broker", "mqtt://mosquitto:1883", "--tracker", "sim1", "--timeout", "5"]
      interval: 30s
      timeout: 10s
      retries: 3
      start_period: 30s

  # Prints every classified segment of every tracker as it arrives.
  listener:
    <<: *streamprim
    profiles: [listener]
    restart: "no"
    command: ["listen", "--broker", "mqtt://mosquitto:1883", "--tracker", "+"]
    healthcheck:
      disable: true

volumes:
  mosquitto-data:
  streamprim-state:
