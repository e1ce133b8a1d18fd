"""A development CA and a certificate per role, for ``--secure`` (docs/security.md).

    python scripts/make_dev_ca.py OUT_DIR [--host NAME_OR_IP ...] [--days N]

Writes into OUT_DIR: ``ca.pem`` and ``ca.key`` (the CA), ``<role>.pem`` and ``<role>.key`` for
each role of ``aec_events.security.ROLES`` (common name: the role), and ``secure.json``, the
config file that ``--secure`` takes. Every certificate names localhost, 127.0.0.1 and each
``--host`` (the hosts the sessions connect to: any role may listen). Keys are EC P-256, made
by the ``openssl`` command. For development only: the CA's key lies beside the certificates,
unencrypted; on a robot keep it off the machines and give each one only its own role's key.
"""

import argparse
import ipaddress
import json
import secrets
import subprocess
import sys
import tempfile
from pathlib import Path

from aec_events.security import ROLES

EC_KEY = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]


def openssl(*args: str) -> None:
    result = subprocess.run(["openssl", *args], capture_output=True, text=True)
    if result.returncode != 0:
        raise SystemExit(f"make_dev_ca: openssl {args[0]} failed: {result.stderr.strip()}")


def subject_alt_names(hosts) -> str:
    names = []
    for host in ("localhost", "127.0.0.1", *hosts):
        try:
            names.append(f"IP:{ipaddress.ip_address(host)}")
        except ValueError:
            names.append(f"DNS:{host}")
    return ",".join(dict.fromkeys(names))


def make_ca(out: Path, days: int) -> None:
    openssl("req", "-x509", "-new", *EC_KEY, "-keyout", str(out / "ca.key"), "-out", str(out / "ca.pem"),
            "-days", str(days), "-subj", "/CN=aec-events development CA",
            "-addext", "basicConstraints=critical,CA:TRUE", "-addext", "keyUsage=critical,keyCertSign,cRLSign")


def make_role(out: Path, role: str, hosts, days: int) -> None:
    """The role's key and its certificate, signed by the CA, for a TLS server and client alike."""
    with tempfile.TemporaryDirectory() as tmp:
        request, extensions = Path(tmp) / "request.csr", Path(tmp) / "extensions.cnf"
        extensions.write_text("basicConstraints=critical,CA:FALSE\nkeyUsage=critical,digitalSignature\n"
                              "extendedKeyUsage=serverAuth,clientAuth\n"
                              f"subjectAltName={subject_alt_names(hosts)}\n")
        openssl("req", "-new", *EC_KEY, "-keyout", str(out / f"{role}.key"), "-out", str(request),
                "-subj", f"/CN={role}")
        openssl("x509", "-req", "-in", str(request), "-CA", str(out / "ca.pem"), "-CAkey", str(out / "ca.key"),
                "-set_serial", f"0x{secrets.token_hex(16)}", "-days", str(days), "-extfile", str(extensions),
                "-out", str(out / f"{role}.pem"))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("out", metavar="OUT_DIR")
    parser.add_argument("--host", action="append", default=[], help="a host name or IP address the "
                        "sessions connect to, besides localhost and 127.0.0.1 (repeat for more)")
    parser.add_argument("--days", type=int, default=365, help="validity of every certificate")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    make_ca(out, args.days)
    for role in ROLES:
        make_role(out, role, args.host, args.days)
    for key in out.glob("*.key"):
        key.chmod(0o600)
    config = {"ca_certificate": "ca.pem",
              "roles": {role: {"certificate": f"{role}.pem", "private_key": f"{role}.key"} for role in ROLES}}
    (out / "secure.json").write_text(json.dumps(config, indent=2) + "\n")
    print(f"{out}: a CA and certificates for {', '.join(ROLES)}; use --secure {out / 'secure.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
