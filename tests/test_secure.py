"""Who may move the eyes: zenoh's TLS with client certificates and its access control by role
(real sessions on loopback, certificates made by scripts/make_dev_ca.py), and the command guard
that the encoder applies to every torsion command."""

import json
import math
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh

from aec_events.command_guard import TORSION_LIMIT_DEG, CommandGuard, CommandNumbering, Rejection
from aec_events.config import TrainConfig
from aec_events.messages import TorsionCommand
from aec_events.nodes import EncoderNode
from aec_events.security import SecureConfig, SecurityError, access_control, tls_endpoints
from aec_events.transport import KEYS, open_session, publish
from helpers import free_endpoint, wait_for

ROOT = Path(__file__).resolve().parents[1]
N = 10  # iterations per fixation


def make_ca(folder: Path) -> SecureConfig:
    subprocess.run([sys.executable, str(ROOT / "scripts" / "make_dev_ca.py"), str(folder)], check=True,
                   capture_output=True, cwd=ROOT)
    return SecureConfig.read(folder / "secure.json")


@pytest.fixture(scope="module")
def pki(tmp_path_factory) -> SecureConfig:
    return make_ca(tmp_path_factory.mktemp("pki"))


@pytest.fixture
def router(pki):
    endpoint = free_endpoint().replace("tcp/", "tls/", 1)
    session = open_session(listen=[endpoint], mode="router", secure=pki, role="router")
    yield session, endpoint
    session.close()


def client(secure, endpoint, role, timeout_s=10.0):
    return open_session(connect=[endpoint], mode="client", connect_timeout_s=timeout_s, secure=secure, role=role)


def command(iteration, seq, cs=1.0, cg=2.0, pre_cs=0.5, pre_cg=-0.5, controller="controller", fixation=None):
    return TorsionCommand(0, iteration, cs, cg, pre_cs, pre_cg, iteration // N if fixation is None else fixation,
                          controller, seq)


# --- transport: certificates and roles ----------------------------------------------------------
def test_a_session_without_a_certificate_of_the_ca_cannot_connect(router, pki, tmp_path):
    _, endpoint = router
    client(pki, endpoint, "sensor").close()  # the CA's certificate connects
    with pytest.raises(zenoh.ZError):        # plain TCP on the TLS port
        open_session(connect=[endpoint.replace("tls/", "tcp/")], mode="client", connect_timeout_s=1)
    config = zenoh.Config()                  # TLS, trusting the CA, but no certificate to show
    for key, value in {"mode": "client", "connect/endpoints": [endpoint], "connect/timeout_ms": 1000,
                       "scouting/multicast/enabled": False,
                       "transport/link/tls/root_ca_certificate": str(pki.ca_certificate)}.items():
        config.insert_json5(key, json.dumps(value))
    with pytest.raises(zenoh.ZError):
        zenoh.open(config)
    with pytest.raises(zenoh.ZError):        # a certificate of another CA, even for the right role
        client(make_ca(tmp_path / "other"), endpoint, "controller", timeout_s=1)


def test_each_role_publishes_under_its_own_keys_only(router, pki):
    """Every role puts on the sensor's, the encoder's and the controller's keys; an encoder's
    subscriber to aec/** gets only the sensor's joints, the encoder's reward and the controller's
    torsion: the router drops the rest."""
    _, endpoint = router
    listener = client(pki, endpoint, "encoder")
    got = []
    subscriber = listener.declare_subscriber("aec/**", lambda s: got.append((str(s.key_expr), s.payload.to_bytes().decode())))
    roles = ("sensor", "encoder", "controller", "recorder", "router")
    sessions = {role: client(pki, endpoint, role) for role in roles}
    keys = (KEYS["joints"], KEYS["reward"], KEYS["torsion"])
    try:
        publishers = {(role, key): sessions[role].declare_publisher(key) for role in roles for key in keys}
        # every publisher has heard of the subscriber: what it puts, it sends to the router
        assert wait_for(lambda: all(p.matching_status.matching for p in publishers.values()), timeout=10)
        for (role, key), publisher in publishers.items():
            publisher.put(role.encode())
        allowed = {(KEYS["joints"], "sensor"), (KEYS["reward"], "encoder"), (KEYS["torsion"], "controller")}
        assert wait_for(lambda: allowed <= set(got), timeout=10)
        time.sleep(0.5)  # what else was put had as long to come as what came
        assert sorted(got) == sorted(allowed)
    finally:
        subscriber.undeclare()
        for session in (*sessions.values(), listener):
            session.close()


def test_the_sensor_and_the_controller_put_their_pictures_on_their_picture_keys_only(router, pki):
    """--images: the sensor's images and camera models, the controller's joint states and TF pass
    the router (tf and tf_static outside aec/**); each other role's put on them is dropped."""
    _, endpoint = router
    listener = client(pki, endpoint, "recorder")
    got = []
    hear = lambda s: got.append((str(s.key_expr), s.payload.to_bytes().decode()))  # noqa: E731
    subscribers = [listener.declare_subscriber(key, hear) for key in ("aec/view/**", "tf", "tf_static")]
    roles = ("sensor", "encoder", "controller", "recorder")
    sessions = {role: client(pki, endpoint, role) for role in roles}
    keys = [KEYS[name] for name in ("left_image", "right_camera_info", "joint_states", "tf", "tf_static")]
    try:
        publishers = {(role, key): sessions[role].declare_publisher(key) for role in roles for key in keys}
        assert wait_for(lambda: all(p.matching_status.matching for p in publishers.values()), timeout=10)
        for (role, key), publisher in publishers.items():
            publisher.put(role.encode())
        allowed = {(KEYS["left_image"], "sensor"), (KEYS["right_camera_info"], "sensor"),
                   (KEYS["joint_states"], "controller"), (KEYS["tf"], "controller"),
                   (KEYS["tf_static"], "controller")}
        assert wait_for(lambda: allowed <= set(got), timeout=10)
        time.sleep(0.5)  # what else was put had as long to come as what came
        assert sorted(got) == sorted(allowed)
    finally:
        for subscriber in subscribers:
            subscriber.undeclare()
        for session in (*sessions.values(), listener):
            session.close()


def test_a_role_cannot_declare_another_nodes_liveliness(router, pki):
    session, endpoint = router
    sensor = client(pki, endpoint, "sensor")
    try:
        # its own and, under it, its restart epoch tokens (aec_events.restart); no other node's
        tokens = [sensor.liveliness().declare_token(f"aec/alive/{name}{tail}")
                  for name in ("controller", "sensor") for tail in ("", "/1/4")]
        alive = lambda: {str(r.ok.key_expr) for r in session.liveliness().get("aec/alive/**") if r.ok}  # noqa: E731
        assert wait_for(lambda: {"aec/alive/sensor", "aec/alive/sensor/1/4"} <= alive(), timeout=10)
        time.sleep(0.5)  # the refused tokens had as long to come
        assert alive() == {"aec/alive/sensor", "aec/alive/sensor/1/4"}
        for token in tokens:
            token.undeclare()
    finally:
        sensor.close()


def test_a_secure_session_speaks_tls_only_and_the_config_is_checked(pki, tmp_path):
    assert tls_endpoints(["tcp/127.0.0.1:7447", "tls/robot:7447"]) == ["tls/127.0.0.1:7447", "tls/robot:7447"]
    with pytest.raises(SecurityError, match="udp/127.0.0.1:7447"):
        tls_endpoints(["udp/127.0.0.1:7447"])
    broken = tmp_path / "secure.json"
    broken.write_text(json.dumps({"ca_certificate": str(pki.ca_certificate),
                                  "roles": {"sensor": {"certificate": "sensor.pem", "private_key": "sensor.key"}}}))
    with pytest.raises(SecurityError, match=r"roles.sensor.certificate: no such file"):
        SecureConfig.read(broken).credentials("sensor")
    broken.write_text(json.dumps({"ca_certificate": "ca.pem", "roles": {"pilot": {}}}))
    with pytest.raises(SecurityError, match="unknown role pilot"):
        SecureConfig.read(broken)
    with pytest.raises(SecurityError, match="no certificate for role 'pilot'"):
        pki.credentials("pilot")
    # a session that holds no role's certificate matches no subject: zenoh denies it everything
    acl = access_control(pki.common_names)
    assert acl["default_permission"] == "deny"
    assert {s["cert_common_names"][0] for s in acl["subjects"]} == set(pki.common_names.values())


def test_up_runs_under_secure_and_the_commands_carry_the_controller_and_its_numbers(pki, tmp_path):
    from aec_events.recording import RecordingReader
    result = subprocess.run([sys.executable, "-m", "aec_events.cli", "up", "--iterations", "20", "--subspaces", "16",
                             "--threads", "1", "--out", str(tmp_path), "--listen", free_endpoint(),
                             "--secure", str(pki.path), "--record", str(tmp_path / "run.mcap")],
                            capture_output=True, text=True, timeout=180)
    assert result.returncode == 0, result.stderr
    assert "router on tls/127.0.0.1:" in result.stderr
    stats = json.loads((tmp_path / "encoder_stats.json").read_text())
    assert stats["dropped"] == {} and len(stats["timeline"]) == 2
    commands = [m for _, m, _ in RecordingReader(tmp_path / "run.mcap").messages(keys=[KEYS["torsion"]])]
    assert len(commands) == 20 and {c.controller for c in commands} == {"controller"}
    seqs = [c.seq for c in commands]
    assert seqs == list(range(seqs[0], seqs[0] + 20)) and seqs[0] > 1


# --- the command guard --------------------------------------------------------------------------
def test_the_guard_accepts_in_order_commands_of_the_controller():
    guard = CommandGuard(N)
    for i in range(N):
        assert guard.check(command(i, seq=100 + i)) == command(i, seq=100 + i)
    guard.on_scored(0)
    guard.on_announced(1)
    assert guard.check(command(N, seq=200)) == command(N, seq=200)  # numbers may jump
    assert guard.check(command(2 * N, seq=201)) == command(2 * N, seq=201)  # the fixation after the sensor's
    edge = TORSION_LIMIT_DEG
    assert isinstance(guard.check(command(2 * N + 1, seq=202, cs=edge, cg=0.0)), TorsionCommand)


@pytest.mark.parametrize("bad, reason", [
    (command(1, seq=11, cs=math.nan), "non_finite"),
    (command(1, seq=11, pre_cg=math.inf), "non_finite"),
    (command(1, seq=11, cs=TORSION_LIMIT_DEG + 0.5, cg=0.0), "out_of_range"),
    (command(1, seq=11, cs=20.0, cg=21.0), "out_of_range"),             # the right eye at 30.5
    (command(1, seq=11, pre_cs=0.0, pre_cg=-61.0), "out_of_range"),     # pre-saccadic, each eye at 30.5
    (command(1, seq=11, controller="sensor"), "wrong_controller"),
    (command(1, seq=11, controller=""), "wrong_controller"),            # an unnumbered (recorded) one
    (command(1, seq=11, fixation=1), "bad_id"),
    (command(0, seq=10), "replayed"),                                   # the same command again
    (command(1, seq=9), "replayed"),                                    # numbered before the last
    (command(0, seq=11), "stale"),                                      # an iteration commanded already
    (command(3 * N, seq=11), "wrong_fixation"),                         # two fixations past the sensor's
])
def test_the_guard_rejects_by_reason_and_a_rejection_changes_nothing(bad, reason):
    guard = CommandGuard(N)
    guard.on_announced(1)
    assert guard.check(command(0, seq=10)) == command(0, seq=10)
    rejected = guard.check(bad)
    assert isinstance(rejected, Rejection) and rejected.reason == reason, rejected
    assert guard.check(command(1, seq=11)) == command(1, seq=11)


def test_a_command_for_a_scored_fixation_is_stale():
    guard = CommandGuard(N)
    guard.on_announced(1)
    guard.on_scored(0)
    assert guard.check(command(5, seq=1)).reason == "stale"
    assert guard.check(command(N, seq=1)) == command(N, seq=1)


def test_the_guard_goes_back_with_a_rewind_and_its_numbers_do_not():
    """A restart sends fixations 1 and 2 again with the same ids: the guard, back at the
    boundary of fixation 1, takes them from a controller numbering on, and still refuses a
    command it applied before the rewind."""
    guard = CommandGuard(N)
    for k in range(3):
        guard.on_announced(k)
        for i in range(N):
            assert guard.check(command(k * N + i, seq=100 + k * N + i)) == command(k * N + i, seq=100 + k * N + i)
        guard.on_scored(k)
    assert guard.check(command(N, seq=500)).reason == "stale"  # without the rewind
    guard.rewind(1, last_seq=105)  # the checkpoint's number is older than the guard's: it stays
    assert guard.last_seq == 100 + 3 * N - 1
    assert guard.check(command(N, seq=100 + N)).reason == "replayed"  # applied before, replayed
    assert guard.check(command(2 * N, seq=500)).reason == "wrong_fixation"  # fixation 1 not announced yet
    guard.on_announced(1)
    assert guard.check(command(N, seq=500)) == command(N, seq=500)
    fresh = CommandGuard(N)  # a restarted encoder: the number from its checkpoint
    fresh.rewind(1, last_seq=100 + N - 1)
    assert fresh.check(command(N, seq=100 + N - 1)).reason == "replayed"
    fresh.on_announced(1)
    assert fresh.check(command(N, seq=100 + N)) == command(N, seq=100 + N)


def test_the_controller_numbers_its_commands_from_its_first_number():
    numbering = CommandNumbering("pilot", first_seq=1000)
    numbered = [numbering.number(command(i, seq=0, controller="")) for i in range(3)]
    assert [(c.controller, c.seq) for c in numbered] == [("pilot", 1000), ("pilot", 1001), ("pilot", 1002)]
    with pytest.raises(ValueError, match="start at 1"):
        CommandNumbering(first_seq=0)


def test_the_encoder_node_counts_the_commands_it_rejects(tmp_path):
    """Without --secure anyone on the network may put on the torsion key: the encoder node's guard
    applies the controller's command once and counts a replay of it, a stale one, one out of
    range, one from another controller and one for a fixation the sensor has not reached."""
    endpoint = free_endpoint()
    router = open_session(listen=[endpoint], mode="router")
    sender = open_session(connect=[endpoint], mode="client", connect_timeout_s=10)
    node = EncoderNode(TrainConfig(iterations=30, n_subspaces=16, threads=1), open_session(
        connect=[endpoint], mode="client", connect_timeout_s=10))
    try:
        publisher = sender.declare_publisher(KEYS["torsion"])
        assert wait_for(lambda: publisher.matching_status.matching, timeout=10)
        sent = [command(0, seq=5), command(0, seq=5), command(1, seq=4), command(1, seq=6, cs=40.0),
                command(1, seq=6, controller="intruder"), command(5 * N, seq=6), command(1, seq=6)]
        for message in sent:
            publish(publisher, message)
        for _ in sent:
            _, message = node.next_message(timeout_s=10)
            node._on_command(message)
    finally:
        node.close()
        node.session.close()
        sender.close()
        router.close()
    assert node.dropped == {"replayed": 2, "out_of_range": 1, "wrong_controller": 1, "wrong_fixation": 1}
    assert node.commands == {0: {0: command(0, seq=5), 1: command(1, seq=6)}}

