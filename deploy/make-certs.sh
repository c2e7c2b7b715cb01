#!/usr/bin/env bash
# Make a certificate authority and one certificate per Zenoh participant, for mutual TLS.
#
#   deploy/make-certs.sh [-d DIR] [-n EXTRA_SAN] [NAME ...]
#
# DIR (default deploy/certs) gets ca.pem (the CA certificate every participant trusts),
# ca.key (keep it off the machines: it signs new certificates), and NAME.pem / NAME.key for
# each NAME (default: router dashboard controller observer). The certificate's common name is
# NAME: the router's access-control policy (deploy/router.json5) grants rights by it.
# Each certificate is valid for both sides of a TLS link (serverAuth + clientAuth) and names
# DNS:NAME, DNS:localhost and IP:127.0.0.1, plus every -n EXTRA_SAN (e.g. -n DNS:router.site.example
# -n IP:10.1.2.3): a participant's address as the others dial it must be among them.
# An existing CA in DIR is reused, so adding a participant later keeps the others valid.
set -euo pipefail

dir=deploy/certs
extra=()
while getopts "d:n:h" opt; do
  case $opt in
    d) dir=$OPTARG ;;
    n) extra+=("$OPTARG") ;;
    *) sed -n '2,13p' "$0"; exit 2 ;;
  esac
done
shift $((OPTIND - 1))
names=("$@")
[ ${#names[@]} -gt 0 ] || names=(router dashboard controller observer)
days=${CERT_DAYS:-825}

mkdir -p "$dir"
umask 077
if [ ! -f "$dir/ca.pem" ]; then
  openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -sha256 \
    -days "$days" -subj "/CN=hydroarm-ca" -keyout "$dir/ca.key" -out "$dir/ca.pem" \
    -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" \
    2>/dev/null
fi

for name in "${names[@]}"; do
  case $name in *[!A-Za-z0-9._-]*|"") echo "bad name: $name" >&2; exit 2 ;; esac
  san="DNS:$name,DNS:localhost,IP:127.0.0.1"
  for e in "${extra[@]+"${extra[@]}"}"; do san="$san,$e"; done
  ext=$(mktemp)
  trap 'rm -f "$ext"' EXIT
  printf '%s\n' "basicConstraints=critical,CA:FALSE" \
    "keyUsage=critical,digitalSignature,keyEncipherment" \
    "extendedKeyUsage=serverAuth,clientAuth" "subjectAltName=$san" > "$ext"
  openssl req -new -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -sha256 \
    -subj "/CN=$name" -keyout "$dir/$name.key" -out "$dir/$name.csr" 2>/dev/null
  openssl x509 -req -in "$dir/$name.csr" -CA "$dir/ca.pem" -CAkey "$dir/ca.key" \
    -CAcreateserial -days "$days" -sha256 -extfile "$ext" -out "$dir/$name.pem" 2>/dev/null
  rm -f "$dir/$name.csr" "$ext"
  echo "$dir/$name.pem  CN=$name  $san"
done
chmod 644 "$dir"/*.pem
