#!/usr/bin/env bash
# Makes the fleet's certificates with openssl: a CA, and one key + certificate per router, map,
# dashboard and vehicle, each with its role's common name (the vehicle id for a vehicle: the
# router's access control matches it).
#
#   deploy/zenoh/make-certs.sh DIR --router router-1:router-1.example.net \
#       --map map --dashboard dashboard --vehicle v0001 --vehicle v0002 ...
#   deploy/zenoh/make-certs.sh DIR --vehicles vehicles.txt      # one id a line, # comments
#
# DIR/ca.pem + DIR/ca.key are made once and reused (keep ca.key offline); a certificate that
# exists is kept (delete it to renew). --router CN:HOST[,HOST...]: the names clients connect
# to (DNS names or IP addresses) go into the certificate's subjectAltName, which the clients
# verify. Certificates are ECDSA P-256, valid for --days (default 825; the CA 3650).
set -euo pipefail

usage() { sed -n '2,13p' "$0" | sed 's/^# \{0,1\}//'; exit 2; }
[ $# -ge 1 ] || usage
dir=$1; shift
days=825
routers=(); maps=(); dashboards=(); vehicles=()
while [ $# -gt 0 ]; do
  case $1 in
    --router) routers+=("$2"); shift 2 ;;
    --map) maps+=("$2"); shift 2 ;;
    --dashboard) dashboards+=("$2"); shift 2 ;;
    --vehicle) vehicles+=("$2"); shift 2 ;;
    --vehicles)
      while read -r line; do
        id=${line%%#*}; id=$(echo "$id" | tr -d '[:space:]')
        [ -n "$id" ] && vehicles+=("$id")
      done < "$2"
      shift 2 ;;
    --days) days=$2; shift 2 ;;
    *) usage ;;
  esac
done
command -v openssl >/dev/null || { echo "make-certs.sh: openssl not found" >&2; exit 1; }
mkdir -p "$dir"
umask 077

if [ ! -f "$dir/ca.pem" ]; then
  openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes \
    -keyout "$dir/ca.key" -out "$dir/ca.pem" -days 3650 -subj "/CN=roadprof fleet CA" \
    -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign"
  echo "made $dir/ca.pem"
fi

# issue NAME CN SAN: NAME.key + NAME.pem signed by the CA, for TLS server and client use.
issue() {
  local name=$1 cn=$2 san=$3
  [ -f "$dir/$name.pem" ] && { echo "kept $dir/$name.pem"; return; }
  local ext; ext=$(mktemp)
  {
    echo "basicConstraints=critical,CA:FALSE"
    echo "keyUsage=critical,digitalSignature"
    echo "extendedKeyUsage=serverAuth,clientAuth"
    [ -n "$san" ] && echo "subjectAltName=$san"
  } > "$ext"
  openssl req -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes \
    -keyout "$dir/$name.key" -out "$dir/$name.csr" -subj "/CN=$cn" 2>/dev/null
  openssl x509 -req -in "$dir/$name.csr" -CA "$dir/ca.pem" -CAkey "$dir/ca.key" \
    -CAcreateserial -out "$dir/$name.pem" -days "$days" -extfile "$ext" 2>/dev/null
  rm -f "$dir/$name.csr" "$ext"
  echo "made $dir/$name.pem (CN=$cn)"
}

for r in "${routers[@]}"; do
  cn=${r%%:*}; hosts=${r#*:}; [ "$hosts" = "$r" ] && hosts=$cn
  san=""
  IFS=, read -ra hs <<< "$hosts"
  for h in "${hs[@]}"; do
    if [[ $h =~ ^[0-9.]+$ || $h == *:* ]]; then san+="${san:+,}IP:$h"; else san+="${san:+,}DNS:$h"; fi
  done
  issue "$cn" "$cn" "$san"
done
for m in "${maps[@]}"; do issue "$m" "$m" ""; done
for d in "${dashboards[@]}"; do issue "$d" "$d" ""; done
for v in "${vehicles[@]}"; do
  [[ $v =~ [/*\$?#[:space:]] ]] && { echo "make-certs.sh: vehicle id '$v' cannot be a key chunk" >&2; exit 2; }
  issue "$v" "$v" ""
done
