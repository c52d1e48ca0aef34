#!/usr/bin/env bash
# Make the TLS material of an inhand deployment: a private CA, a certificate for the hub
# (the Zenoh router) and one per edge agent (one per sensor), plus a password per device
# for Zenoh's user/password admission (the router's dictionary file). Needs openssl >= 1.1.1
# (Debian/Raspberry Pi OS: `apt-get install -y openssl`).
#
#   deploy/make-certs.sh [--out DIR] [--san SAN]... [--days N] [--force] [--new-ca] DEVICE...
#
#   DEVICE      `hub`, `viewer` (a read-only watcher: inhand-hub view, monitor), or
#               `RIG/SENSOR` for an edge agent (e.g. gr2/left gr2/right m2/thumb)
#   --out DIR   where the files go (default ./inhand-tls; created 0700)
#   --san SAN   an extra subjectAltName of the hub's certificate, the address the Pis use to
#               reach it: IP:192.168.1.10 or DNS:hub.lab (repeatable; localhost and
#               127.0.0.1 are always included, for tests and tools on the hub itself).
#               Kept in DIR/hub.sans: later runs without --san reuse them (edit it to change)
#   --days N    validity of device certificates (default 825; the CA gets 10 years)
#   --force     replace the keys and passwords of the DEVICEs named (re-keying a Pi)
#   --new-ca    with --force: replace the CA's key too (every certificate must then be re-made
#               and re-installed: name every device)
#
# Files in DIR (keys 0600): ca.pem ca.key; hub.pem hub.key hub.password;
# edge-RIG-SENSOR.pem .key .password; usrpwd.txt (`user:password` lines, for the router's
# transport/auth/usrpwd/dictionary_file). Certificate subjects (what the router's access
# control matches): CN=hub, CN=viewer, CN=edge:RIG:SENSOR. Usernames: hub, viewer, edge-RIG-SENSOR.
#
# Idempotent: what exists and is consistent is kept; a missing certificate, one expiring
# within 30 days, one not signed by the current CA or with other SANs is re-issued from
# the existing key (certificates are public; no secret changes). A key or password is never
# overwritten without --force, and a file that belongs to another device (its CN differs)
# stops the run.
set -euo pipefail
umask 077

out=inhand-tls
days=825
ca_days=3650
force=0
new_ca=0
sans=()
devices=()
renew_s=$((30 * 24 * 3600))
name_re='^[A-Za-z0-9_][A-Za-z0-9_.-]{0,63}$'

die() { echo "make-certs: $*" >&2; exit 1; }
say() { echo "make-certs: $*"; }

while [ $# -gt 0 ]; do
    case "$1" in
        --out) [ $# -ge 2 ] || die "--out needs a folder"; out="$2"; shift 2 ;;
        --san) [ $# -ge 2 ] || die "--san needs IP:ADDR or DNS:NAME"; sans+=("$2"); shift 2 ;;
        --days) [ $# -ge 2 ] || die "--days needs a number"; days="$2"; shift 2 ;;
        --force) force=1; shift ;;
        --new-ca) new_ca=1; shift ;;
        -h|--help) sed -n '2,29p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
        -*) die "unknown option $1 (see --help)" ;;
        *) devices+=("$1"); shift ;;
    esac
done

command -v openssl >/dev/null 2>&1 \
    || die "openssl is not installed (Debian/Raspberry Pi OS: sudo apt-get install -y openssl)"
[ "${#devices[@]}" -gt 0 ] || die "name at least one device: hub, viewer and/or RIG/SENSOR (see --help)"
[[ "$days" =~ ^[1-9][0-9]{0,4}$ ]] || die "--days must be a whole number of days, got '$days'"
[ "$new_ca" -eq 0 ] || [ "$force" -eq 1 ] || die "--new-ca replaces the CA's key: add --force to confirm"
for san in "${sans[@]+"${sans[@]}"}"; do
    [[ "$san" =~ ^(IP:[0-9A-Fa-f.:]+|DNS:[A-Za-z0-9.*-]+)$ ]] \
        || die "--san '$san' must be IP:ADDRESS or DNS:NAME"
done

mkdir -p "$out"
chmod 0700 "$out"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT

# ----------------------------------------------------------------------------- helpers
new_key() {  # FILE: a fresh EC P-256 key (PKCS#8), unless one exists and --force is absent
    local key="$1" replace="$2"
    if [ -e "$key" ] && [ "$replace" -eq 0 ]; then
        return 0
    fi
    [ ! -e "$key" ] || say "replacing the key $key (--force)"
    openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$key.tmp" 2>/dev/null
    chmod 0600 "$key.tmp"
    mv -f "$key.tmp" "$key"
    return 1  # a new key: its certificate must be re-issued
}

new_password() {  # FILE
    local file="$1" replace="$2"
    if [ -e "$file" ] && [ "$replace" -eq 0 ]; then
        return 0
    fi
    openssl rand -hex 24 > "$file.tmp"
    chmod 0600 "$file.tmp"
    mv -f "$file.tmp" "$file"
}

subject_cn() {  # CERT -> its subject's CN
    openssl x509 -in "$1" -noout -subject -nameopt multiline 2>/dev/null \
        | sed -n 's/^ *commonName *= *//p'
}

cert_sans() {  # CERT -> its SANs, one per line, sorted, as IP:x / DNS:y
    openssl x509 -in "$1" -noout -ext subjectAltName 2>/dev/null \
        | tail -n +2 | tr ',' '\n' | sed 's/^ *//; s/IP Address:/IP:/' | grep -v '^$' | sort || true
}

same_public_key() {  # CERT KEY
    [ "$(openssl x509 -in "$1" -noout -pubkey 2>/dev/null)" = "$(openssl pkey -in "$2" -pubout 2>/dev/null)" ]
}

issue() {  # STEM CN EKU SANS(comma list or empty): sign STEM.key's certificate with the CA
    local stem="$1" cn="$2" eku="$3" san="$4"
    cat > "$work/req.cnf" <<EOF
[req]
distinguished_name = dn
prompt = no
[dn]
O = inhand
CN = $cn
EOF
    {
        echo "basicConstraints = critical, CA:FALSE"
        echo "keyUsage = critical, digitalSignature"
        echo "extendedKeyUsage = $eku"
        echo "subjectKeyIdentifier = hash"
        echo "authorityKeyIdentifier = keyid"
        [ -z "$san" ] || echo "subjectAltName = $san"
    } > "$work/ext.cnf"
    openssl req -new -config "$work/req.cnf" -key "$out/$stem.key" -out "$work/$stem.csr"
    openssl x509 -req -in "$work/$stem.csr" -CA "$out/ca.pem" -CAkey "$out/ca.key" \
        -set_serial "0x$(openssl rand -hex 16)" -days "$days" -sha256 \
        -extfile "$work/ext.cnf" -out "$out/$stem.pem.tmp" 2>/dev/null
    chmod 0644 "$out/$stem.pem.tmp"
    mv -f "$out/$stem.pem.tmp" "$out/$stem.pem"
}

# ----------------------------------------------------------------------------- the CA
ca_new=0
if [ -e "$out/ca.key" ] && [ "$new_ca" -eq 0 ]; then
    :
else
    new_key "$out/ca.key" "$new_ca" || ca_new=1
fi
if [ "$ca_new" -eq 1 ] || [ ! -e "$out/ca.pem" ] || ! same_public_key "$out/ca.pem" "$out/ca.key"; then
    [ ! -e "$out/ca.pem" ] || [ "$ca_new" -eq 1 ] \
        || die "$out/ca.pem does not belong to $out/ca.key: remove it or use --force --new-ca"
    cat > "$work/ca.cnf" <<EOF
[req]
distinguished_name = dn
prompt = no
x509_extensions = v3_ca
[dn]
O = inhand
CN = inhand CA
[v3_ca]
basicConstraints = critical, CA:TRUE, pathlen:0
keyUsage = critical, keyCertSign, cRLSign
subjectKeyIdentifier = hash
EOF
    openssl req -x509 -new -config "$work/ca.cnf" -key "$out/ca.key" -sha256 -days "$ca_days" \
        -set_serial "0x$(openssl rand -hex 16)" -out "$out/ca.pem.tmp"
    chmod 0644 "$out/ca.pem.tmp"
    mv -f "$out/ca.pem.tmp" "$out/ca.pem"
    say "made the CA $out/ca.pem"
fi

# ----------------------------------------------------------------------------- devices
seen=" "
for dev in "${devices[@]}"; do
    if [ "$dev" = hub ]; then
        stem=hub cn=hub eku="serverAuth, clientAuth"
        if [ "${#sans[@]}" -gt 0 ]; then
            printf '%s\n' "${sans[@]}" > "$out/hub.sans"
        elif [ -e "$out/hub.sans" ]; then
            mapfile -t sans < "$out/hub.sans"
        fi
        san="DNS:localhost,IP:127.0.0.1"
        for s in "${sans[@]+"${sans[@]}"}"; do san="$san,$s"; done
    elif [ "$dev" = viewer ]; then
        # inhand-hub view on another machine: may watch, never publish (the router's ACL)
        stem=viewer cn=viewer eku="clientAuth" san=""
    else
        [[ "$dev" == */* ]] || die "device '$dev' must be 'hub', 'viewer' or RIG/SENSOR, e.g. gr2/left"
        rig="${dev%%/*}" sensor="${dev#*/}"
        [[ "$rig" =~ $name_re ]] || die "rig name '$rig' of '$dev': use 1-64 letters, digits, '_', '.', '-'"
        [[ "$sensor" =~ $name_re ]] || die "sensor name '$sensor' of '$dev': use 1-64 letters, digits, '_', '.', '-'"
        stem="edge-$rig-$sensor" cn="edge:$rig:$sensor" eku="clientAuth" san=""
    fi
    case "$seen" in *" $stem "*) die "device '$dev' is named twice (or clashes as $stem with another)" ;; esac
    seen="$seen$stem "

    if [ -e "$out/$stem.pem" ] && [ "$force" -eq 0 ]; then
        have="$(subject_cn "$out/$stem.pem")"
        [ "$have" = "$cn" ] || die "$out/$stem.pem is the certificate of CN=$have, not $cn: " \
            "two devices share the file name; rename one or use --force"
    fi
    fresh_key=0
    new_key "$out/$stem.key" "$force" || fresh_key=1
    new_password "$out/$stem.password" "$force"

    why=""
    if [ "$fresh_key" -eq 1 ] || [ ! -e "$out/$stem.pem" ]; then
        why="new"
    elif ! same_public_key "$out/$stem.pem" "$out/$stem.key"; then
        why="it did not match its key"
    elif ! openssl verify -CAfile "$out/ca.pem" "$out/$stem.pem" >/dev/null 2>&1; then
        why="it was not signed by the current CA"
    elif ! openssl x509 -in "$out/$stem.pem" -noout -checkend "$renew_s" >/dev/null; then
        why="it expires within 30 days"
    elif [ "$(cert_sans "$out/$stem.pem")" != "$(tr ',' '\n' <<<"$san" | grep -v '^$' | sort || true)" ]; then
        why="its subjectAltNames changed"
    fi
    if [ -n "$why" ]; then
        issue "$stem" "$cn" "$eku" "$san"
        say "issued $out/$stem.pem (CN=$cn${san:+, SAN $san}): $why"
    else
        say "kept $out/$stem.pem (CN=$cn)"
    fi
done

# The router's dictionary: every device password in the folder, so it stays consistent.
: > "$work/usrpwd.txt"
for pw in "$out"/*.password; do
    [ -e "$pw" ] || continue
    user="$(basename "$pw" .password)"
    printf '%s:%s\n' "$user" "$(tr -d '\n' < "$pw")" >> "$work/usrpwd.txt"
done
install -m 0600 "$work/usrpwd.txt" "$out/usrpwd.txt"
say "wrote $out/usrpwd.txt ($(wc -l < "$out/usrpwd.txt") users)"
