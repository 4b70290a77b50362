#!/usr/bin/env bash
# Makes a certificate authority for a fleet and one certificate per name, signed by it, for
# the mutual TLS of aggregator-secure.json5 and agent-secure.json5 (test fleets; a real
# fleet's CA key belongs offline).
#   config/make-certs.sh DIR NAME...     e.g. config/make-certs.sh certs aggregator bot1
# Writes DIR/fleet-ca.pem (+ key), and DIR/NAME.pem, DIR/NAME-key.pem valid for the DNS name
# NAME, localhost and 127.0.0.1. An existing CA in DIR is reused.
set -euo pipefail
if [ $# -lt 2 ]; then
  echo "usage: $0 DIR NAME..." >&2
  exit 2
fi
dir=$1
shift
mkdir -p "$dir"
cd "$dir"
if [ ! -f fleet-ca.pem ]; then
  openssl req -x509 -newkey rsa:3072 -nodes -keyout fleet-ca-key.pem -out fleet-ca.pem \
    -days 365 -subj "/CN=fleet CA" 2>/dev/null
fi
for name in "$@"; do
  openssl req -newkey rsa:3072 -nodes -keyout "$name-key.pem" -out "$name.csr" \
    -subj "/CN=$name" -addext "subjectAltName=DNS:$name,DNS:localhost,IP:127.0.0.1" 2>/dev/null
  openssl x509 -req -in "$name.csr" -CA fleet-ca.pem -CAkey fleet-ca-key.pem -CAcreateserial \
    -out "$name.pem" -days 365 -copy_extensions copy 2>/dev/null
  rm -f "$name.csr"
done
