#!/bin/sh
# ptca — generate a THROWAWAY certificate authority and a router certificate for Zenoh TLS
# (docs/deploy.md). For tests and first trials only: a real deployment uses its own CA and keeps
# private keys off git (deploy/.gitignore ignores *.key, *.pem and deploy/certs/).
#
#   deploy/make-test-certs.sh [OUTDIR] [SAN ...]
#
#   OUTDIR  where to write (default deploy/certs), created if missing
#   SAN     names the router is reached by, as openssl subjectAltName entries
#           (default: IP:127.0.0.1 DNS:localhost), e.g. IP:192.168.1.10 DNS:ptca-router.lan
#
# Keys are ECDSA P-256 (fast to make; rustls, hence Zenoh, accepts them).
# Writes: ca.pem, ca.key           the CA (hosts trust ca.pem: transport/link/tls/root_ca_certificate)
#         router.pem, router.key   the router's certificate and key, signed by the CA
#                                  (transport/link/tls/listen_certificate, listen_private_key)
#         client.pem, client.key   a client certificate (CN=ptca-client), for mutual TLS only
#                                  (enable_mtls, connect_certificate, connect_private_key)
# Zenoh checks the router's name against the SANs when a client connects (verify_name_on_connect,
# on by default): connect to an address or name listed here.
set -eu

out=${1:-deploy/certs}
[ $# -gt 0 ] && shift
if [ $# -eq 0 ]; then set -- IP:127.0.0.1 DNS:localhost; fi
san=$(printf '%s,' "$@"); san=${san%,}
days=${PTCA_CERT_DAYS:-30}

command -v openssl >/dev/null || { echo "make-test-certs.sh: openssl not found" >&2; exit 1; }
mkdir -p "$out"
umask 077
tmp=$(mktemp -d); trap 'rm -rf "$tmp"' EXIT

openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -sha256 -days "$days" \
  -keyout "$out/ca.key" -out "$out/ca.pem" -subj "/CN=ptca test CA" \
  -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" 2>/dev/null

leaf() {  # leaf NAME CN EXTENDED_KEY_USAGE [SAN]
  openssl req -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -sha256 -keyout "$out/$1.key" -out "$tmp/$1.csr" \
    -subj "/CN=$2" 2>/dev/null
  {
    echo "basicConstraints=critical,CA:FALSE"
    echo "keyUsage=critical,digitalSignature,keyEncipherment"
    echo "extendedKeyUsage=$3"
    [ -n "${4:-}" ] && echo "subjectAltName=$4"
  } > "$tmp/$1.ext"
  openssl x509 -req -in "$tmp/$1.csr" -CA "$out/ca.pem" -CAkey "$out/ca.key" -CAcreateserial \
    -CAserial "$tmp/ca.srl" -days "$days" -sha256 -extfile "$tmp/$1.ext" -out "$out/$1.pem" 2>/dev/null
}
leaf router ptca-router serverAuth "$san"
leaf client ptca-client clientAuth
chmod 644 "$out/ca.pem" "$out/router.pem" "$out/client.pem"
echo "make-test-certs.sh: wrote $out/{ca,router,client}.{pem,key} (router SAN: $san, valid $days days)"
