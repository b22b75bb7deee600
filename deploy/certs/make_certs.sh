#!/usr/bin/env bash
# Generate the mutual-TLS material of the compute units' Zenoh routers: one CA and one certificate per
# unit (CN = unit name, subjectAltName DNS:localhost plus any names in FORKSENSE_CERT_SAN, extendedKeyUsage
# serverAuth + clientAuth, because every router both listens and connects). The routers' access control
# matches these CNs (deploy/zenoh/router_<unit>.json5), so the CN is the unit's identity.
#
# Usage: deploy/certs/make_certs.sh [OUT_DIR] [UNIT ...]
#   OUT_DIR defaults to deploy/certs/generated (gitignored: private keys are never committed);
#   units default to: sensor gpu safety. OUT_DIR gets ca.pem and each unit's <unit>.pem + <unit>.key:
#   unit X is given ca.pem, X.pem and X.key, nothing else. The CA's private key is kept apart, in
#   FORKSENSE_CA_DIR (default: OUT_DIR-ca, beside OUT_DIR, also gitignored), so that shipping OUT_DIR (or
#   a unit's files) never lets a unit mint a certificate for another name. Keep that folder offline.
#   An existing CA there is reused, so that units can be added.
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
ca_dir="${FORKSENSE_CA_DIR:-${out%/}-ca}"
mkdir -p "$out" "$ca_dir"
umask 077  # private keys readable by their owner only
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT

if [ -f "$out/ca.key" ] && [ ! -f "$ca_dir/ca.key" ]; then  # made by an earlier version: move it apart
  mv "$out/ca.key" "$ca_dir/ca.key"
  cp "$out/ca.pem" "$ca_dir/ca.pem"
fi
if [ ! -f "$ca_dir/ca.pem" ] || [ ! -f "$ca_dir/ca.key" ]; then
  openssl req -x509 -newkey rsa:2048 -nodes -sha256 -days "$days" \
    -keyout "$ca_dir/ca.key" -out "$ca_dir/ca.pem" -subj "/O=forksense/CN=forksense-ca" \
    -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" \
    2>/dev/null
fi
rm -f "$out/ca.key"  # never beside the units' files
cp "$ca_dir/ca.pem" "$out/ca.pem"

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
  openssl x509 -req -sha256 -days "$days" -in "$work/$unit.csr" -CA "$ca_dir/ca.pem" -CAkey "$ca_dir/ca.key" \
    -CAserial "$work/ca.srl" -CAcreateserial -out "$out/$unit.pem" -extfile "$ext" 2>/dev/null
  openssl verify -CAfile "$out/ca.pem" "$out/$unit.pem" >/dev/null
done
chmod 644 "$out"/*.pem
echo "make_certs.sh: certificates for ${units[*]} in $out (unit X gets ca.pem, X.pem, X.key); CA key in $ca_dir"
