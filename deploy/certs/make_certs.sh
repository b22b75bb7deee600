#!/usr/bin/env bash
# Generate the mutual-TLS material of the compute units' Zenoh routers: one CA and one certificate per
# unit (CN = unit name, subjectAltName DNS:localhost plus any names in FORKSENSE_CERT_SAN, extendedKeyUsage
# serverAuth + clientAuth, because every router both listens and connects). The routers' access control
# matches these CNs (deploy/zenoh/router_<unit>.json5), so the CN is the unit's identity.
#
# Usage: deploy/certs/make_certs.sh [OUT_DIR] [UNIT ...]
#   OUT_DIR defaults to deploy/certs/generated (gitignored: private keys are never committed);
#   units default to: sensor gpu safety. An existing CA in OUT_DIR is reused, so that units can be added.
#   FORKSENSE_CERT_DAYS (default 825) and FORKSENSE_CERT_SAN (e.g. "DNS:sensor.fk1,IP:10.0.0.2") adjust.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
out="${1:-$here/generated}"
shift || true
units=("$@")
[ "${#units[@]}" -gt 0 ] || units=(sensor gpu safety)
days="${FORKSENSE_CERT_DAYS:-825}"
san="DNS:localhost${FORKSENSE_CERT_SAN:+,$FORKSENSE_CERT_SAN}"

command -v openssl >/dev/null || { echo "make_certs.sh: openssl not found" >&2; exit 2; }
mkdir -p "$out"
umask 077  # private keys readable by their owner only
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT

if [ ! -f "$out/ca.pem" ] || [ ! -f "$out/ca.key" ]; then
  openssl req -x509 -newkey rsa:2048 -nodes -sha256 -days "$days" \
    -keyout "$out/ca.key" -out "$out/ca.pem" -subj "/O=forksense/CN=forksense-ca" \
    -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" \
    2>/dev/null
fi

for unit in "${units[@]}"; do
  case "$unit" in
    *[!a-z0-9_]* | "") echo "make_certs.sh: unit name must match [a-z0-9_]+: '$unit'" >&2; exit 2 ;;
  esac
  ext="$work/$unit.ext"
  printf '%s\n' "basicConstraints=critical,CA:FALSE" \
    "keyUsage=critical,digitalSignature,keyEncipherment" \
    "extendedKeyUsage=serverAuth,clientAuth" "subjectAltName=$san" >"$ext"
  openssl req -newkey rsa:2048 -nodes -sha256 -keyout "$out/$unit.key" -out "$work/$unit.csr" \
    -subj "/O=forksense/CN=$unit" 2>/dev/null
  openssl x509 -req -sha256 -days "$days" -in "$work/$unit.csr" -CA "$out/ca.pem" -CAkey "$out/ca.key" \
    -CAserial "$work/ca.srl" -CAcreateserial -out "$out/$unit.pem" -extfile "$ext" 2>/dev/null
  openssl verify -CAfile "$out/ca.pem" "$out/$unit.pem" >/dev/null
done
chmod 644 "$out"/*.pem
echo "make_certs.sh: CA and certificates for ${units[*]} in $out"
