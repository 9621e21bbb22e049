#!/usr/bin/env bash
# Generates everything secret that the split (vehicle/shore) deployment needs, into OUT_DIR
# (default deploy/secrets/, which is git-ignored; never commit its content). Run it on the machine
# that keeps the CA; what it writes is kept apart by where it may go:
#
#   ca/ca.key, ca/ca.pem, ca/ca.srl      the private CA. Stays on this machine: it is never mounted
#                                        into a container or copied to a vehicle or shore host.
#   deploy/<side>/router/                the <side> Zenoh router: ca.pem, router.pem, router.key
#   deploy/<side>/<identity>/            one bundle per identity (a service, or `operator` for a
#                                        person's tools): ca.pem, cert.pem, cert.key (CN <side>.<identity>)
#                                        and zenoh.json5, its Zenoh client config (mTLS)
#
# Each container and systemd unit gets its own bundle only (deploy/vehicle/compose.yaml,
# deploy/shore/compose.yaml, deploy/systemd/uvla@.service): the routers' access control names
# identities by their certificate's common name, so one service's key does not open another's
# rights. There is no password file: a per-identity certificate is the credential (a password
# beside it in the same bundle would add nothing, and the router would need every one of them).
# A bundle is visible in its container at $UVLA_SECRETS_MOUNT/<side>/<identity>.
#
# Environment (all optional):
#   UVLA_SECRETS_MOUNT   where deploy/ is visible to the services (default /etc/uvla/secrets, the
#                        compose mounts and the systemd units use the same path)
#   VEHICLE_ROUTER_ENDPOINT / SHORE_ROUTER_ENDPOINT   (default tls/vehicle-router:7447, tls/shore-router:7447)
#   VEHICLE_ROUTER_SAN / SHORE_ROUTER_SAN             extra subjectAltName entries, e.g. "DNS:shore.example.org"
#   CONNECT_TIMEOUT_MS   client connect timeout; -1 (default) waits for the router forever
#   CERT_DAYS            validity of the certificates (default 365)
#   VEHICLES             a fleet on one shore: "auv0 auv1 auv2" adds per-vehicle identities beside
#                        the above, so that one vehicle's credentials cannot speak for another:
#                        deploy/vehicle/<identity>.<v>/ (CN vehicle.<identity>.<v>), the vehicle's router
#                        deploy/vehicle/router.<v>/, and its link emulator's shore identity
#                        deploy/shore/link_emu.<v>/ (CN shore.link_emu.<v>). The routers' configs for
#                        these: python deploy/zenoh/build_fleet.py auv0 auv1 auv2. In VEHICLE_ROUTER_ENDPOINT
#                        and VEHICLE_ROUTER_SAN, {v} stands for the vehicle id (e.g. tls/{v}-router:7447).
#   SECRETS_GID          group that may read deploy/ (10001 = the containers' user)
# Re-running keeps the existing CA and certificates unless FORCE=1.
set -euo pipefail

OUT_DIR=${1:-"$(cd "$(dirname "$0")" && pwd)/secrets"}
MOUNT=${UVLA_SECRETS_MOUNT:-/etc/uvla/secrets}
VEHICLE_EP=${VEHICLE_ROUTER_ENDPOINT:-tls/vehicle-router:7447}
SHORE_EP=${SHORE_ROUTER_ENDPOINT:-tls/shore-router:7447}
TIMEOUT_MS=${CONNECT_TIMEOUT_MS:--1}
DAYS=${CERT_DAYS:-365}
FORCE=${FORCE:-0}
VEHICLES=${VEHICLES:-}

# Identities per side: must match the subjects of deploy/zenoh/{vehicle,shore}.json5.
VEHICLE_IDS="sim camera enhance mpc cerebellum heuristic_vlm link_emu recorder diag operator mavlink_bridge ros2_bridge foxglove_live sonar"
SHORE_IDS="brain_gateway heuristic_vlm link_emu recorder operator"
# Shore identities that a vehicle carries (one per vehicle in a fleet): deploy/zenoh/build_fleet.py's PER_VEHICLE_ON_SHORE.
SHORE_PER_VEHICLE_IDS="link_emu"
for v in $VEHICLES; do
  [[ "$v" =~ ^[a-z0-9][a-z0-9_-]*$ ]] || { echo "make_certs: vehicle id '$v': lower-case letters, digits, - and _" >&2; exit 2; }
done

command -v openssl >/dev/null || { echo "make_certs: openssl not found" >&2; exit 1; }
umask 027
mkdir -p "$OUT_DIR"
cd "$OUT_DIR"
mkdir -p ca deploy/vehicle deploy/shore

# The layout before per-identity bundles kept the CA at the top and shared client keys and password
# files beside it: keep the CA, drop the rest (it would otherwise linger, readable, next to deploy/).
if [[ -s ca.key && ! -s ca/ca.key ]]; then
  mv ca.key ca.pem ca/ && { [[ ! -f ca.srl ]] || mv ca.srl ca/; }
  echo "make_certs: moved the existing CA to $OUT_DIR/ca/"
fi
for old in vehicle-users.txt shore-users.txt {vehicle-router,shore-router,vehicle,shore,link}.{pem,key}; do
  rm -f "$old"
done
for id in $VEHICLE_IDS; do rm -f "vehicle/$id.json5"; done
for id in $SHORE_IDS; do rm -f "shore/$id.json5"; done
rmdir vehicle shore 2>/dev/null || true

if [[ "$FORCE" == 1 || ! -s ca/ca.pem ]]; then
  # A CA + leaves: rustls refuses a self-signed leaf used as its own root.
  openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -keyout ca/ca.key -out ca/ca.pem \
    -days "$DAYS" -subj "/CN=uvla-ca" \
    -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" 2>/dev/null
fi

leaf() {  # leaf DIR FILE CN SAN: DIR/FILE.{pem,key} signed by the CA, and DIR/ca.pem
  local dir=$1 file=$2 cn=$3 san=$4
  mkdir -p "$dir"
  cp ca/ca.pem "$dir/ca.pem"
  [[ "$FORCE" != 1 && -s "$dir/$file.pem" ]] && return 0
  openssl req -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -keyout "$dir/$file.key" -out "$dir/$file.csr" \
    -subj "/CN=$cn" 2>/dev/null
  printf 'subjectAltName=%s\nbasicConstraints=CA:FALSE\nkeyUsage=digitalSignature,keyEncipherment\nextendedKeyUsage=serverAuth,clientAuth\n' \
    "$san" >"$dir/$file.ext"
  openssl x509 -req -in "$dir/$file.csr" -CA ca/ca.pem -CAkey ca/ca.key -CAcreateserial -CAserial ca/ca.srl \
    -out "$dir/$file.pem" -days "$DAYS" -extfile "$dir/$file.ext" 2>/dev/null
  rm -f "$dir/$file.csr" "$dir/$file.ext"
}

client_config() {  # client_config SIDE ID ENDPOINT
  local side=$1 id=$2 ep=$3 exit_on_failure=false at="$MOUNT/$1/$2"
  [[ "$TIMEOUT_MS" -ge 0 ]] && exit_on_failure=true
  cat >"deploy/$side/$id/zenoh.json5" <<EOF
// Generated by deploy/make_certs.sh: the Zenoh client of '$id' on the $side router (identity
// $side.$id, the common name of cert.pem). Secret: it names this identity's private key.
{
  mode: "client",
  connect: {
    endpoints: ["$ep"],
    timeout_ms: $TIMEOUT_MS,
    exit_on_failure: $exit_on_failure,
    retry: { period_init_ms: 200, period_max_ms: 1000, period_increase_factor: 2 },
  },
  scouting: { multicast: { enabled: false } },
  transport: {
    link: {
      tls: {
        root_ca_certificate: "$at/ca.pem",
        enable_mtls: true,
        connect_private_key: "$at/cert.key",
        connect_certificate: "$at/cert.pem",
      },
    },
  },
}
EOF
}

side() {  # side SIDE ENDPOINT ROUTER_SAN IDS...
  local side=$1 ep=$2 san=$3 id
  shift 3
  leaf "deploy/$side/router" router "$side.router" "$san"
  for id in "$@"; do
    leaf "deploy/$side/$id" cert "$side.$id" "DNS:$side.$id"
    client_config "$side" "$id" "$ep"
  done
}

# shellcheck disable=SC2086
side vehicle "$VEHICLE_EP" "DNS:vehicle-router,DNS:localhost,IP:127.0.0.1${VEHICLE_ROUTER_SAN:+,$VEHICLE_ROUTER_SAN}" $VEHICLE_IDS
# shellcheck disable=SC2086
side shore "$SHORE_EP" "DNS:shore-router,DNS:localhost,IP:127.0.0.1${SHORE_ROUTER_SAN:+,$SHORE_ROUTER_SAN}" $SHORE_IDS

for v in $VEHICLES; do  # a fleet: each vehicle's own identities (deploy/zenoh/build_fleet.py names them alike)
  vep=${VEHICLE_EP//\{v\}/$v}
  vsan=${VEHICLE_ROUTER_SAN:-}
  vsan=${vsan//\{v\}/$v}
  leaf "deploy/vehicle/router.$v" router "vehicle.router.$v" "DNS:vehicle-router,DNS:$v-router,DNS:localhost,IP:127.0.0.1${vsan:+,$vsan}"
  for id in $VEHICLE_IDS; do
    leaf "deploy/vehicle/$id.$v" cert "vehicle.$id.$v" "DNS:vehicle.$id.$v"
    client_config vehicle "$id.$v" "$vep"
  done
  for id in $SHORE_PER_VEHICLE_IDS; do
    leaf "deploy/shore/$id.$v" cert "shore.$id.$v" "DNS:shore.$id.$v"
    client_config shore "$id.$v" "$SHORE_EP"
  done
done

# Owner read/write, group read (umask 027); openssl writes keys 600 whatever the umask. On a Docker
# host give deploy/ to the containers' group (SECRETS_GID=10001, see docker/Dockerfile) so the
# read-only bind mounts are readable; ca/ stays the owner's alone.
find deploy -name '*.key' -exec chmod 640 {} +
chmod -R go-rwx ca
if [[ -n "${SECRETS_GID:-}" ]]; then
  chgrp -R "$SECRETS_GID" deploy
fi
echo "make_certs: wrote $OUT_DIR (deploy/ is mounted as $MOUNT; ca/ stays here)"
