"""``--secure CONFIG``: zenoh's TLS with mutual authentication, and its access control, so that
only the sensor may publish on ``aec/sensor/**``, only the encoder on ``aec/encoder/**``, only
the controller on ``aec/controller/**``, and with ``--images`` the sensor its images and camera
models, the controller the head's joint states and TF (``PICTURE_KEYS``; docs/security.md).

Every session proves its role with a certificate signed by the run's CA; the common name on
the certificate is the role (``SecureConfig``). The session that listens (``up``'s router, or a
node given ``--listen``) checks each connecting session's certificate and applies the access
control, keyed by those common names, to every message that passes it: what a role may not do
is dropped there, never forwarded. A session under ``--secure`` speaks TLS only.

The config file is JSON, its paths relative to the file (``scripts/make_dev_ca.py`` writes one):

    {"ca_certificate": "ca.pem",
     "roles": {"sensor": {"certificate": "sensor.pem", "private_key": "sensor.key"}, ...}}

a role's ``common_name`` is its name unless the entry says otherwise.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from .command_guard import CONTROLLER_IDENTITY
from .transport import ALIVE, KEY_PREFIX, KEYS

ROLES = ("router", "sensor", "encoder", "controller", "recorder")
PUBLISHERS = ("sensor", "encoder", "controller")      # each publishes under aec/<role>/**
# the pictures of --images (aec_events.pictures) go on the keys ROS tools know, outside
# aec/<role>/**: each drawing node may put on its own ones, exactly, and every role hear them
PICTURE_KEYS = {"sensor": tuple(KEYS[f"{eye}_{what}"] for eye in ("left", "right") for what in ("image", "camera_info")),
                "controller": (KEYS["joint_states"], KEYS["tf"], KEYS["tf_static"])}
TOKENS = {"sensor": "sensor", "encoder": "encoder", "controller": "controller", "recorder": "record"}
SESSION_ROLES = {"record": "recorder", "replay": "sensor"}  # a command's session -> its role
TLS = "transport/link/tls/"


class SecurityError(ValueError):
    """A ``--secure`` config that cannot be used: named with its file and the problem."""


@dataclass(frozen=True)
class Credentials:
    """One role's: the CA that signs every role, the role's certificate and private key."""
    role: str
    ca_certificate: Path
    certificate: Path
    private_key: Path


@dataclass(frozen=True)
class SecureConfig:
    """A ``--secure`` file, read: ``path`` (to hand on to the processes ``up`` starts), the CA,
    and per role its certificate and key and the common name on its certificate. A role's
    files are looked for when its ``credentials`` are asked for: a machine needs only its own."""
    path: Path
    ca_certificate: Path
    roles: dict[str, tuple[Path, Path]]   # role -> (certificate, private key)
    common_names: dict[str, str]          # role -> the common name on its certificate

    @classmethod
    def read(cls, path) -> "SecureConfig":
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except OSError as exc:
            raise SecurityError(f"--secure {path}: {exc.strerror}") from None
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise SecurityError(f"--secure {path}: not JSON ({exc})") from None
        if not isinstance(data, dict) or not isinstance(data.get("roles"), dict):
            raise SecurityError(f"--secure {path}: expected an object with 'ca_certificate' and 'roles'")
        unknown = sorted(set(data["roles"]) - set(ROLES))
        if unknown:
            raise SecurityError(f"--secure {path}: unknown role {', '.join(unknown)}: the roles are "
                                f"{', '.join(ROLES)}")

        def file(value, key: str) -> Path:
            if not isinstance(value, str) or not value:
                raise SecurityError(f"--secure {path}: {key} must be a file name")
            return path.parent / value
        roles, names = {}, {}
        for role, entry in data["roles"].items():
            if not isinstance(entry, dict):
                raise SecurityError(f"--secure {path}: roles.{role} must be an object")
            roles[role] = (file(entry.get("certificate"), f"roles.{role}.certificate"),
                           file(entry.get("private_key"), f"roles.{role}.private_key"))
            names[role] = entry.get("common_name", role)
            if not isinstance(names[role], str) or not names[role]:
                raise SecurityError(f"--secure {path}: roles.{role}.common_name must be a name")
        if len(set(names.values())) < len(names):
            raise SecurityError(f"--secure {path}: two roles share a common name: {names}")
        return cls(path, file(data.get("ca_certificate"), "ca_certificate"), roles, names)

    def credentials(self, role: str) -> Credentials:
        """The role's files, each checked to be there."""
        if role not in self.roles:
            raise SecurityError(f"--secure {self.path}: no certificate for role {role!r}")
        files = {"ca_certificate": self.ca_certificate, f"roles.{role}.certificate": self.roles[role][0],
                 f"roles.{role}.private_key": self.roles[role][1]}
        for key, found in files.items():
            if not found.is_file():
                raise SecurityError(f"--secure {self.path}: {key}: no such file {found}")
        return Credentials(role, *files.values())

    @property
    def controller_identity(self) -> str:
        """The name the controller signs its commands with and the encoder expects."""
        return self.common_names.get("controller", CONTROLLER_IDENTITY)


def role_of(session_name: str) -> str:
    """The role a command's session holds: a node its own, ``record`` the recorder's, ``replay``
    the sensor's (so the router passes a replay's sensor channels and drops its recorded
    commands and rewards)."""
    return SESSION_ROLES.get(session_name, session_name)


def tls_endpoints(endpoints) -> list[str]:
    """The endpoints as TLS ones: ``tls/`` kept, ``tcp/`` (the default endpoint's) made ``tls/``
    on the same address; any other protocol is an error (it would bypass the certificates)."""
    out = []
    for endpoint in endpoints:
        protocol, _, address = str(endpoint).partition("/")
        if protocol not in ("tls", "tcp") or not address:
            raise SecurityError(f"--secure: endpoint {endpoint!r} is not TLS: use tls/HOST:PORT")
        out.append(f"tls/{address}")
    return out


def tls_settings(credentials: Credentials) -> dict:
    """zenoh config keys -> values: mutual TLS with the role's certificate on both sides (it may
    listen and connect), the CA checking the other side's, and the server's name checked
    against its certificate."""
    return {TLS + "root_ca_certificate": str(credentials.ca_certificate),
            TLS + "listen_certificate": str(credentials.certificate),
            TLS + "listen_private_key": str(credentials.private_key),
            TLS + "connect_certificate": str(credentials.certificate),
            TLS + "connect_private_key": str(credentials.private_key),
            TLS + "enable_mtls": True,
            TLS + "verify_name_on_connect": True}


def access_control(common_names: dict[str, str]) -> dict:
    """zenoh's ``access_control`` section: everything denied but, for each role's certificate,
    subscribing to and receiving ``aec/**``, its own liveliness token (and those under it: the
    restart protocol's ``aec/alive/<role>/<epoch>/<fixation>``), and (the sensor, the
    encoder, the controller) putting under its own ``aec/<role>/**``, the sensor and the
    controller on their ``PICTURE_KEYS`` too; ``tf`` and ``tf_static``, outside ``aec/**``, may
    be subscribed to and received as well. A session without one of the roles' common names may
    do nothing."""
    everything = [f"{KEY_PREFIX}/**", KEYS["tf"], KEYS["tf_static"]]
    rules = [{"id": "receive", "permission": "allow", "flows": ["egress"], "key_exprs": everything,
              "messages": ["put", "declare_subscriber", "liveliness_token",
                           "declare_liveliness_subscriber", "liveliness_query"]},
             {"id": "subscribe", "permission": "allow", "flows": ["ingress"], "key_exprs": everything,
              "messages": ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"]}]
    subjects = [{"id": role, "cert_common_names": [name]} for role, name in common_names.items()]
    policies = [{"id": "everyone", "rules": ["receive", "subscribe"], "subjects": list(common_names)}]
    for role in common_names:
        own = []
        if role in TOKENS:
            rules.append({"id": f"{role}-alive", "permission": "allow", "flows": ["ingress"],
                          "messages": ["liveliness_token"],
                          # and under it the restart protocol's epoch tokens (aec_events.restart)
                          "key_exprs": [f"{ALIVE}/{TOKENS[role]}", f"{ALIVE}/{TOKENS[role]}/**"]})
            own.append(f"{role}-alive")
        if role in PUBLISHERS:
            rules.append({"id": f"{role}-publish", "permission": "allow", "flows": ["ingress"],
                          "messages": ["put"], "key_exprs": [f"{KEY_PREFIX}/{role}/**", *PICTURE_KEYS.get(role, ())]})
            own.append(f"{role}-publish")
        if own:
            policies.append({"id": role, "rules": own, "subjects": [role]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def zenoh_settings(secure: SecureConfig, role: str, listening: bool) -> dict:
    """zenoh config keys -> values for a session of ``role``: its TLS, and where it listens
    (it is the one others connect to) the access control."""
    settings = tls_settings(secure.credentials(role))
    if listening:
        settings["access_control"] = access_control(secure.common_names)
    return settings
