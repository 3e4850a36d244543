#!/bin/sh
# Start Mosquitto with authentication on: at the first start, create the password file and
# one client account, "streamprim", with a random password. The password is written to
# the secrets volume, which the streamprim containers mount read-only and read through
# STREAMPRIM_BROKER_PASSWORD_FILE; it is never printed. Later starts keep both files.
#
# docker/compose.yaml runs this as the mosquitto service's entrypoint. Paths can be moved
# (tests run this script on the real Mosquitto in a temporary directory):
#   MOSQUITTO_CONFIG   the configuration (default /mosquitto/config/mosquitto.conf)
#   MOSQUITTO_SECRETS  where passwd and streamprim.password live (default /mosquitto/secrets)
#   MOSQUITTO_BIN      the broker (default: mosquitto on PATH)
set -eu

conf="${MOSQUITTO_CONFIG:-/mosquitto/config/mosquitto.conf}"
secrets="${MOSQUITTO_SECRETS:-/mosquitto/secrets}"
user="streamprim"

mkdir -p "$secrets"
if [ ! -s "$secrets/passwd" ]; then
    umask 077
    # 32 characters from the kernel's random source, shell- and URL-safe
    password="$(tr -dc 'A-Za-z0-9' < /dev/urandom | head -c 32)"
    mosquitto_passwd -c -b "$secrets/passwd" "$user" "$password"
    printf '%s\n' "$password" > "$secrets/$user.password"
    # the streamprim containers run as an unprivileged user of their own: they may read
    # the client password (the volume is theirs and the broker's only), not the hashes
    chmod 0644 "$secrets/$user.password"
    echo "mosquitto-entrypoint: created $secrets/passwd with user '$user'" >&2
fi
if id mosquitto > /dev/null 2>&1; then
    # the broker drops root for its own user, which must read the password file
    chown mosquitto "$secrets/passwd"
fi
chmod 0600 "$secrets/passwd"

exec "${MOSQUITTO_BIN:-mosquitto}" -c "$conf"
