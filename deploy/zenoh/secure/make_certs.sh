#!/usr/bin/env bash
# Test certificates for the secured profile: a CA and a router certificate signed by it (X.509 v3,
# subjectAltName DNS:localhost, IP:127.0.0.1 plus whatever names/addresses you add; rustls
# accepts nothing less).
#
#   deploy/zenoh/secure/make_certs.sh [OUT_DIR] [EXTRA_SAN...]
#   e.g. deploy/zenoh/secure/make_certs.sh deploy/zenoh/secure/certs IP:192.168.1.10 DNS:router.lab
#
# OUT_DIR (default deploy/zenoh/secure/certs, git-ignored) receives ca.pem, ca.key, router.pem,
# router.key. For a real deployment use your organisation's CA; these are for tests and trials.
set -euo pipefail
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
OUT="${1:-$HERE/certs}"; shift $(( $# > 0 ? 1 : 0 ))
DAYS="${AHL_CERT_DAYS:-30}"
SAN="DNS:localhost,IP:127.0.0.1"
for extra in "$@"; do SAN="$SAN,$extra"; done
mkdir -p "$OUT"; chmod 700 "$OUT"
cd "$OUT"
openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -days "$DAYS" \
  -keyout ca.key -out ca.pem -subj "/CN=ahl-test-ca" \
  -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" 2>/dev/null
openssl req -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes \
  -keyout router.key -out router.csr -subj "/CN=ahl-router" 2>/dev/null
printf 'basicConstraints=CA:FALSE\nkeyUsage=critical,digitalSignature,keyEncipherment\nextendedKeyUsage=serverAuth\nsubjectAltName=%s\n' "$SAN" >router.ext
openssl x509 -req -in router.csr -CA ca.pem -CAkey ca.key -CAcreateserial -days "$DAYS" \
  -extfile router.ext -out router.pem 2>/dev/null
rm -f router.csr router.ext ca.srl
chmod 600 ca.key router.key
echo "certificates in $OUT (router SAN: $SAN)"
