#!/usr/bin/env bash
# Provision the hub desktop (Debian/Ubuntu, Python >= 3.11) for one real rig: a system user in
# the 'dialout' group, a virtual environment under /opt/inhand with the package and its `hub`
# extra, the rig's configs in /etc/inhand (the hub as the Zenoh router of the rig's LAN), the
# servo adapter's udev rule, optionally the lab's TLS certificates, and the daemon's unit.
#
#   sudo deploy/provision-hub.sh --rig m2|gr2 [--certs DIR] [--source DIR] [--stage DIR]
#
#   --rig NAME     which rig: installs deploy/rigs/NAME/hub-lan.toml as /etc/inhand/hub.toml and
#                  deploy/rigs/NAME/gripper.toml beside it (servo port /dev/inhand-servo, the
#                  calibration kept in /var/lib/inhand); existing files are kept (the new ones
#                  go beside them as *.new)
#   --certs DIR    the folder deploy/make-certs.sh wrote (ca.pem, hub.pem, hub.key, usrpwd.txt,
#                  hub.password): Zenoh over TLS with mutual authentication and access control
#                  (deploy/zenoh/tls/README.md); the hub then listens on tls/0.0.0.0:7447
#   --source DIR   the inhand source tree to install (default: the tree holding this script)
#   --stage DIR    only write the configs it would install into DIR and stop (no root needed,
#                  nothing else changes): to review them first
#
# Then calibrate the hand, and start the daemon (the script prints the commands;
# docs/bringup.md has the whole bring-up).
set -euo pipefail

PREFIX=/opt/inhand
VENV="$PREFIX/venv"
CONF_DIR=/etc/inhand
STATE_DIR=/var/lib/inhand
SERVICE_USER=inhand
UNIT=/etc/systemd/system/inhand-hub.service
UDEV_RULE=/etc/udev/rules.d/99-inhand-dynamixel.rules

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
source_dir="$(cd "$here/.." && pwd)"
rig=""
certs=""
stage=""

die() { echo "provision-hub: $*" >&2; exit 1; }

while [ $# -gt 0 ]; do
    case "$1" in
        --rig) [ $# -ge 2 ] || die "--rig needs m2 or gr2"; rig="$2"; shift 2 ;;
        --certs) [ $# -ge 2 ] || die "--certs needs the folder make-certs.sh wrote"; certs="$2"; shift 2 ;;
        --source) [ $# -ge 2 ] || die "--source needs a folder"; source_dir="$2"; shift 2 ;;
        --stage) [ $# -ge 2 ] || die "--stage needs a folder"; stage="$2"; shift 2 ;;
        -h|--help) sed -n '2,21p' "$0"; exit 0 ;;
        *) die "unknown option $1 (see --help)" ;;
    esac
done

[ -n "$rig" ] || die "--rig m2|gr2 is needed"
rig_dir="$here/rigs/$rig"
[ -f "$rig_dir/hub-lan.toml" ] || die "no rig '$rig': $rig_dir/hub-lan.toml not found (m2 or gr2)"
[ -f "$rig_dir/gripper.toml" ] || die "$rig_dir/gripper.toml not found"
hand="$(sed -n 's/^hand = "\([a-z0-9_-]*\)".*/\1/p' "$rig_dir/gripper.toml" | head -n 1)"
[ -n "$hand" ] || die "$rig_dir/gripper.toml names no hand"
if [ -n "$certs" ]; then
    for f in ca.pem hub.pem hub.key usrpwd.txt hub.password; do
        [ -f "$certs/$f" ] || die "$certs/$f not found: make it with deploy/make-certs.sh --out $certs --san IP:<this desktop's address> hub $rig/..."
    done
fi

# The configs, written into $1: hub.toml (the LAN router; with --certs, the TLS file instead of
# the plain listen) and gripper.toml (the udev rule's port, the calibration in the state folder).
write_configs() {
    local out="$1"
    if [ -n "$certs" ]; then
        sed -e '/^listen = \["tcp\/0\.0\.0\.0:7447"\]/d' -e '/^mode = "router"/d' \
            -e "s|^\[zenoh\]$|[zenoh]\nconfig_file = \"$CONF_DIR/zenoh/hub-router.json5\"   # TLS: mode and listen are the file's|" \
            "$rig_dir/hub-lan.toml" > "$out/hub.toml"
        if grep -q '^listen = \|^mode = "router"' "$out/hub.toml" || ! grep -q '^config_file = ' "$out/hub.toml"; then
            die "$rig_dir/hub-lan.toml: its [zenoh] section is not the shipped one; set config_file by hand"
        fi
    else
        cp "$rig_dir/hub-lan.toml" "$out/hub.toml"
    fi
    sed -e 's|^port = "/dev/ttyUSB0"|port = "/dev/inhand-servo"|' \
        -e "s|^calibration = \"\".*|calibration = \"$STATE_DIR/gripper-$hand.calibration.toml\"|" \
        "$rig_dir/gripper.toml" > "$out/gripper.toml"
    grep -q '^port = "/dev/inhand-servo"' "$out/gripper.toml" || die "$rig_dir/gripper.toml: no [bus] port to point at /dev/inhand-servo"
    if [ -n "$certs" ]; then
        install -d "$out/zenoh"
        cp "$here/zenoh/tls/hub-router.json5" "$out/zenoh/hub-router.json5"
        # The hub's other programs (monitor, twin, inhand-hub job) log in as the hub.
        sed "s|password: \"[^\"]*\"|password: \"$(tr -d '\n' < "$certs/hub.password")\"|" \
            "$here/zenoh/tls/hub-client.json5" > "$out/zenoh/hub-client.json5"
    fi
}

if [ -n "$stage" ]; then
    install -d "$stage"
    write_configs "$stage"
    echo "provision-hub: the configs for rig $rig are in $stage (nothing installed)"
    exit 0
fi

[ "$(id -u)" -eq 0 ] || die "run as root (sudo $0 ...)"
[ -f "$source_dir/pyproject.toml" ] || die "$source_dir is not the inhand source tree (no pyproject.toml)"
[ -f "$here/systemd/inhand-hub.service" ] || die "unit file $here/systemd/inhand-hub.service not found"

echo "== packages"
apt-get update -q
apt-get install -y -q --no-install-recommends python3 python3-venv python3-pip
python3 -c 'import sys; sys.exit(sys.version_info < (3, 11))' || die "Python >= 3.11 is needed"

echo "== user $SERVICE_USER"
if ! id -u "$SERVICE_USER" >/dev/null 2>&1; then
    useradd --system --home-dir "$STATE_DIR" --no-create-home --shell /usr/sbin/nologin "$SERVICE_USER"
fi
usermod -a -G dialout "$SERVICE_USER"

echo "== virtual environment $VENV (the hub extra)"
install -d -m 0755 "$PREFIX"
[ -x "$VENV/bin/python" ] || python3 -m venv "$VENV"
"$VENV/bin/python" -m pip install --quiet --upgrade pip
"$VENV/bin/python" -m pip install --quiet "${source_dir}[hub]"
"$VENV/bin/inhand-hub" --version

echo "== configs $CONF_DIR, state $STATE_DIR"
install -d -m 0750 -o root -g "$SERVICE_USER" "$CONF_DIR"
install -d -m 0750 -o "$SERVICE_USER" -g "$SERVICE_USER" "$STATE_DIR" "$STATE_DIR/hub"
staged="$(mktemp -d)"
write_configs "$staged"
# Configs hold passwords with TLS: root-owned, readable by the service's group only.
place() {
    local src="$1" dst="$2"
    if [ -e "$dst" ]; then
        echo "keeping the existing $dst (new one: $dst.new)"
        dst="$dst.new"
    fi
    install -m 0640 -o root -g "$SERVICE_USER" "$src" "$dst"
}
place "$staged/hub.toml" "$CONF_DIR/hub.toml"
place "$staged/gripper.toml" "$CONF_DIR/gripper.toml"
if [ -n "$certs" ]; then
    echo "== TLS: $CONF_DIR/tls, $CONF_DIR/zenoh"
    install -d -m 0750 -o root -g "$SERVICE_USER" "$CONF_DIR/tls" "$CONF_DIR/zenoh"
    install -m 0644 "$certs/ca.pem" "$certs/hub.pem" "$CONF_DIR/tls/"
    install -m 0640 -o root -g "$SERVICE_USER" "$certs/hub.key" "$certs/usrpwd.txt" "$CONF_DIR/tls/"
    place "$staged/zenoh/hub-router.json5" "$CONF_DIR/zenoh/hub-router.json5"
    place "$staged/zenoh/hub-client.json5" "$CONF_DIR/zenoh/hub-client.json5"
fi
rm -rf "$staged"

echo "== udev rule $UDEV_RULE (the servo adapter: /dev/inhand-servo, latency timer 1 ms)"
install -m 0644 "$here/udev/99-inhand-dynamixel.rules" "$UDEV_RULE"
udevadm control --reload-rules && udevadm trigger --subsystem-match=tty || true

echo "== systemd unit $UNIT"
install -m 0644 "$here/systemd/inhand-hub.service" "$UNIT"
systemctl daemon-reload
systemctl enable inhand-hub.service

client=""
[ -n "$certs" ] && client=" --zenoh-config $CONF_DIR/zenoh/hub-client.json5"
cat <<NEXT

Done (not started). Next, with the object in the hand:
  1. the servos answer:   sudo -u $SERVICE_USER $VENV/bin/inhand-hub gripper --config $CONF_DIR/gripper.toml ping
  2. calibrate the hand:  sudo -u $SERVICE_USER $VENV/bin/inhand-hub gripper --config $CONF_DIR/gripper.toml calibrate
  3. start the daemon:    sudo systemctl start inhand-hub && journalctl -u inhand-hub -f
  4. once the Pis run:    $VENV/bin/inhand-hub monitor --rig $rig$client
NEXT
