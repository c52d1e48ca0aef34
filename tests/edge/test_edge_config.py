"""The edge agent's config: the shipped examples load, and every mistake names file and key."""

from __future__ import annotations

from pathlib import Path

import pytest

from inhand.common.config import from_dict
from inhand.common.errors import ConfigError
from inhand.edge.config import EdgeConfig, load_edge_config
from inhand.twin.camera import SyntheticSection
from tests.conftest import REPO

EXAMPLES = {
    "deploy/rigs/m2/edge-thumb.toml": ("m2", "thumb", "synthetic"),
    "deploy/rigs/gr2/edge-left.toml": ("gr2", "left", "synthetic"),
    "deploy/rigs/gr2/edge-right.toml": ("gr2", "right", "synthetic"),
    **{f"deploy/rigs/{rig}/edge-{sensor}-{camera}.toml": (rig, sensor, camera)
       for rig, sensor in (("m2", "thumb"), ("gr2", "left"), ("gr2", "right")) for camera in ("opencv", "picamera")},
}


@pytest.mark.parametrize("rel", sorted(EXAMPLES))
def test_shipped_configs_load(rel: str) -> None:
    cfg = load_edge_config(REPO / rel)
    assert isinstance(cfg, EdgeConfig)
    assert (cfg.rig, cfg.sensor, cfg.source.kind) == EXAMPLES[rel]
    assert cfg.publish.preview_hz <= 2.0


def test_twin_edge_configs_render_what_the_twin_draws() -> None:
    """The synthetic camera must render the twin's window and pins (size, shape, pin size)."""
    from inhand.twin.config import load_twin_config
    from inhand.twin.world import World

    for rig, sensors in (("m2", ("thumb",)), ("gr2", ("left", "right"))):
        world = World.from_config(load_twin_config(REPO / f"deploy/rigs/{rig}/twin.toml"))
        for s in sensors:
            table = load_edge_config(REPO / f"deploy/rigs/{rig}/edge-{s}.toml").source.synthetic
            mine = from_dict(SyntheticSection, table).render
            twin = world.render[s]
            for name in ("width", "height", "window", "pin_radius", "glints", "vignetting"):
                assert getattr(mine, name) == getattr(twin, name), (rig, s, name)


@pytest.mark.parametrize("rel", sorted(r for r in EXAMPLES if EXAMPLES[r][2] != "synthetic"))
def test_real_camera_configs_lock_exposure_and_use_a_saved_reference(rel: str) -> None:
    cfg = load_edge_config(REPO / rel)
    if cfg.source.kind == "opencv":
        cam = cfg.source.opencv
        assert (cam.device, cam.backend, cam.fourcc, cam.width, cam.height) == ("/dev/video0", "v4l2", "MJPG", 640, 480)
        assert cam.exposure is not None and cam.white_balance_k is not None
    else:
        pc = cfg.source.picamera
        assert pc.exposure_us is not None and pc.analogue_gain is not None and pc.colour_gains is not None
    assert cfg.reference_file and not cfg.calibrate.at_start
    assert cfg.zenoh.mode == "client" and cfg.zenoh.connect == ("tcp/192.168.1.10:7447",)  # provision-pi --hub


def write(tmp_path: Path, body: str) -> Path:
    p = tmp_path / "edge.toml"
    p.write_text('rig = "gr2"\nsensor = "left"\n' + body)
    return p


def test_minimal_config_has_working_defaults(tmp_path: Path) -> None:
    cfg = load_edge_config(write(tmp_path, ""))
    assert cfg.source.kind == "opencv" and cfg.calibrate.at_start
    assert cfg.reconnect.backoff_min_s <= cfg.reconnect.backoff_max_s


@pytest.mark.parametrize(("body", "words"), [
    ("colour = 1\n", ["unknown key 'colour'"]),
    ("[publish]\npreview_hz = 5.0\n", ["'publish.preview_hz'", "out of range"]),
    ("[publish]\njpeg_quality = 'high'\n", ["'publish.jpeg_quality'", "integer"]),
    ("[source]\nkind = 'webcam'\n", ["'source.kind'", "'opencv'"]),
    ("[source]\nkind = 'video'\n", ["[source]", "source.video.path"]),
    ("[source]\nkind = 'images'\n", ["source.images.folder"]),
    ("[source.opencv]\nfourcc = 'MJPEG'\n", ["fourcc", "4 ASCII"]),
    ("[source.opencv]\ndevice = 1.5\n", ["'source.opencv.device'"]),
    ("[source.synthetic.render]\npin_radius = 0.1\n", ["pin_radius"]),
    ("[reconnect]\nbackoff_min_s = 5.0\nbackoff_max_s = 1.0\n", ["[reconnect]", "backoff_min_s"]),
    ("[detect]\nmin_area = 50\nmax_area = 10\n", ["[detect]", "min_area"]),
    ("[track]\ngate_pitch = 9.0\n", ["'track.gate_pitch'"]),
    ("[calibrate]\nframes = 0\n", ["'calibrate.frames'"]),
    ("[zenoh]\nmode = 'broker'\n", ["'zenoh.mode'"]),
    ("frame_timeout_s = -1\n", ["'frame_timeout_s'"]),
])
def test_config_errors_name_the_file_and_the_key(tmp_path: Path, body: str, words: list[str]) -> None:
    path = write(tmp_path, body)
    with pytest.raises(ConfigError) as err:
        load_edge_config(path)
    msg = str(err.value)
    assert str(path) in msg
    for w in words:
        assert w in msg, msg


def test_missing_names_and_bad_names_are_errors(tmp_path: Path) -> None:
    p = tmp_path / "edge.toml"
    p.write_text('rig = "gr2"\n')
    with pytest.raises(ConfigError, match="missing required key 'sensor'"):
        load_edge_config(p)
    p.write_text('rig = "gr2"\nsensor = "left/*"\n')
    with pytest.raises(ConfigError, match="not a valid name"):
        load_edge_config(p)
    with pytest.raises(ConfigError, match="not found"):
        load_edge_config(tmp_path / "absent.toml")


def test_relative_paths_are_relative_to_the_config_file(tmp_path: Path) -> None:
    (tmp_path / "frames").mkdir()
    path = write(tmp_path, 'reference_file = "ref.json"\n[source]\nkind = "images"\n'
                           '[source.images]\nfolder = "frames"\n')
    cfg = load_edge_config(path)
    assert cfg.reference_file == str(tmp_path.resolve() / "ref.json")
    assert cfg.source.images.folder == str(tmp_path.resolve() / "frames")
    cfg = load_edge_config(write(tmp_path, 'reference_file = "/abs/ref.json"\n'))
    assert cfg.reference_file == "/abs/ref.json"


# ----------------------------------------------------------------------------- deploy/
def unit_settings(path: Path) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for line in path.read_text().splitlines():
        line = line.strip()
        if line and not line.startswith(("#", "[")) and "=" in line:
            k, v = line.split("=", 1)
            out.setdefault(k, []).append(v)
    return out


def test_systemd_unit_is_hardened_and_runs_the_agent_command() -> None:
    import shlex

    from inhand.common.cli import build_parser
    from inhand.edge.cli import COMMANDS

    kv = unit_settings(REPO / "deploy/systemd/inhand-edge.service")
    expected = {
        "Restart": "on-failure", "User": "inhand", "SupplementaryGroups": "video",
        "NoNewPrivileges": "yes", "ProtectSystem": "strict", "PrivateTmp": "yes",
        "ProtectHome": "yes", "DevicePolicy": "closed", "KillSignal": "SIGTERM",
        "RestartPreventExitStatus": "2", "StateDirectory": "inhand",
    }
    for key, value in expected.items():
        assert kv.get(key) == [value], key
    assert kv["CapabilityBoundingSet"] == [""] and "char-video4linux rw" in kv["DeviceAllow"]
    assert 5 <= int(kv["TimeoutStopSec"][0]) <= 60
    argv = shlex.split(kv["ExecStart"][0])
    assert argv[0] == "/opt/inhand/venv/bin/inhand-edge"
    args = build_parser("inhand-edge", "", COMMANDS).parse_args(argv[1:])
    assert (args.command, args.config) == ("run", "/etc/inhand/edge.toml")


def test_provision_script_is_valid_bash_and_installs_only_the_edge_extra() -> None:
    import subprocess

    script = REPO / "deploy/provision-pi.sh"
    assert subprocess.run(["bash", "-n", str(script)], capture_output=True).returncode == 0
    text = script.read_text()
    assert '"${source_dir}[edge]"' in text
    assert "[hub]" not in text and "[dev]" not in text
    assert "--system-site-packages" in text and "usermod -a -G video" in text
    assert '--hub ADDRESS' in text and "--stage DIR" in text
    assert "systemd/inhand-edge.service" in text
    # picamera2 from apt needs the system's numpy: the numeric stack from apt, inhand without deps
    assert "python3-picamera2 python3-numpy python3-scipy python3-opencv" in text
    assert '--no-deps "$source_dir"' in text and '--constraint "$pins"' in text


def test_provision_hub_script_installs_the_hub_extra_the_udev_rule_and_the_unit(tmp_path: Path) -> None:
    import subprocess

    script = REPO / "deploy/provision-hub.sh"
    assert subprocess.run(["bash", "-n", str(script)], capture_output=True).returncode == 0
    text = script.read_text()
    assert '"${source_dir}[hub]"' in text and "usermod -a -G dialout" in text
    assert "udev/99-inhand-dynamixel.rules" in text and "systemd/inhand-hub.service" in text
    for rig in ("m2", "gr2"):  # --stage: what it would install, without root
        out = tmp_path / rig
        done = subprocess.run(["bash", str(script), "--rig", rig, "--stage", str(out)], capture_output=True, text=True)
        assert done.returncode == 0, done.stderr
        from inhand.hub.config import load_hub_config, load_rig_gripper

        cfg = load_hub_config(out / "hub.toml")
        gcfg = load_rig_gripper(cfg)
        assert cfg.zenoh.mode == "router" and cfg.zenoh.listen == ("tcp/0.0.0.0:7447",)
        assert gcfg.bus.port == "/dev/inhand-servo"  # the udev rule's link
        assert gcfg.calibration == f"/var/lib/inhand/gripper-{rig}.calibration.toml"
    bad = subprocess.run(["bash", str(script), "--rig", "m3", "--stage", str(tmp_path / "x")],
                         capture_output=True, text=True)
    assert bad.returncode == 1 and "no rig 'm3'" in bad.stderr
