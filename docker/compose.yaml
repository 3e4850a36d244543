# streamprim on one tracker host: a Mosquitto broker and the live daemon, plus optional
# profiles for a simulated tracker and a terminal listener. Run from the repository root:
#
#   docker compose -f docker/compose.yaml up -d                      # broker + daemon on /dev/fastrak
#   docker compose -f docker/compose.yaml --profile listener run --rm listener
#   docker compose -f docker/compose.yaml --profile emulator up mosquitto emulator   # no hardware
#
# Environment (or a .env file beside this one): FASTRAK_DEVICE (host serial device,
# default /dev/fastrak, see drivers/udev/99-fastrak.rules), DIALOUT_GID (the host's dialout
# group id, default 20), TRACKER (tracker id, default arm1), MQTT_PORT (host port, 1883),
# MQTT_BIND (host address the broker is published on, default 127.0.0.1: this host only).
# docker/README.md explains each service.
#
# The broker requires a user name and password: its entrypoint creates the account
# "streamprim" with a random password at the first start, in the mqtt-secrets volume, which
# the streamprim services mount read-only (STREAMPRIM_BROKER_PASSWORD_FILE).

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
  environment: &broker-credentials
    STREAMPRIM_BROKER: mqtt://mosquitto:1883
    STREAMPRIM_BROKER_USERNAME: streamprim
    STREAMPRIM_BROKER_PASSWORD_FILE: /run/secrets/mqtt/streamprim.password
  volumes: &secrets-ro
    - mqtt-secrets:/run/secrets/mqtt:ro

services:
  mosquitto:
    image: eclipse-mosquitto:2
    restart: unless-stopped
    entrypoint: ["/bin/sh", "/mosquitto-entrypoint.sh"]
    ports:
      - "${MQTT_BIND:-127.0.0.1}:${MQTT_PORT:-1883}:1883"
    volumes:
      - ./mosquitto.conf:/mosquitto/config/mosquitto.conf:ro
      - ./mosquitto-entrypoint.sh:/mosquitto-entrypoint.sh:ro
      - mosquitto-data:/mosquitto/data
      - mqtt-secrets:/mosquitto/secrets
    healthcheck:
      test: ["CMD-SHELL", "mosquitto_sub -h localhost -u streamprim -P \"$$(cat /mosquitto/secrets/streamprim.password)\" -t '$$SYS/broker/uptime' -C 1 -W 3"]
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
      <<: *broker-credentials
      STREAMPRIM_TRACKER: ${TRACKER:-arm1}
    volumes:
      - mqtt-secrets:/run/secrets/mqtt:ro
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
  mqtt-secrets:
  streamprim-state:
