#!/usr/bin/env bash
# Certificates for Zenoh's mutual TLS (deploy/coordinator-mtls.json5, deploy/worker-mtls.json5),
# made with openssl: the steps of deploy/README.md, section 5, in one script.
#
#   deploy/make-certificates.sh ca DIR                     DIR/ca.pem, DIR/ca-key.pem
#   deploy/make-certificates.sh coordinator DIR HOST...    DIR/coordinator.pem, -key.pem
#   deploy/make-certificates.sh worker DIR [NAME]          DIR/NAME.pem, -key.pem (NAME: worker)
#
# HOST...: every name or address that workers give to --connect (tls/HOST:7447); localhost and
# 127.0.0.1 are always added, for the processes that `bfc-coordinator start` starts itself.
# The coordinator and worker steps sign with DIR/ca.pem and DIR/ca-key.pem. Keep ca-key.pem on
# the machine where you sign, never on a coordinator or worker. Keys are EC P-256, unencrypted
# (a service must read them unattended), and readable by their owner only.
set -euo pipefail

usage() {
    sed -n '5,7p' "$0" | sed 's/^# *//' >&2
    exit 2
}

[ $# -ge 2 ] || usage
step=$1 dir=$2
shift 2
mkdir -p "$dir"
umask 077

# A key and a certificate request for subject $2, signed by the CA with the extensions in $3.
sign() {
    local name=$1 subject=$2 extensions=$3
    openssl req -new -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -subj "/CN=$subject" \
        -keyout "$dir/$name-key.pem" -out "$dir/$name.csr" 2>/dev/null
    openssl x509 -req -in "$dir/$name.csr" -CA "$dir/ca.pem" -CAkey "$dir/ca-key.pem" \
        -set_serial "0x$(openssl rand -hex 16)" -days 825 -extfile <(printf '%s\n' "$extensions") \
        -out "$dir/$name.pem" 2>/dev/null
    rm -f "$dir/$name.csr"
    chmod 644 "$dir/$name.pem"
    echo "$dir/$name.pem and $dir/$name-key.pem (signed by $dir/ca.pem)"
}

case $step in
ca)
    openssl req -x509 -new -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -days 3650 \
        -subj "/CN=bfc certificate authority" \
        -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" \
        -keyout "$dir/ca-key.pem" -out "$dir/ca.pem" 2>/dev/null
    chmod 644 "$dir/ca.pem"
    echo "$dir/ca.pem (give it to every machine) and $dir/ca-key.pem (keep it here)"
    ;;
coordinator)
    [ $# -ge 1 ] || usage
    names="DNS:localhost,IP:127.0.0.1"
    for host in "$@"; do
        if [[ $host =~ ^[0-9.]+$ || $host == *:* ]]; then
            names="$names,IP:$host"
        else
            names="$names,DNS:$host"
        fi
    done
    # serverAuth for the workers; clientAuth too, so that the coordinator's own --worker-processes
    # and --procs processes can present the same certificate (connect_certificate).
    sign coordinator "$1" "basicConstraints=critical,CA:FALSE
keyUsage=critical,digitalSignature
extendedKeyUsage=serverAuth,clientAuth
subjectAltName=$names"
    ;;
worker)
    name=${1:-worker}
    sign "$name" "$name" "basicConstraints=critical,CA:FALSE
keyUsage=critical,digitalSignature
extendedKeyUsage=clientAuth"
    ;;
*)
    usage
    ;;
esac
