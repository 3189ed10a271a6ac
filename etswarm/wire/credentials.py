"""Per-run identities: a certificate authority and a key pair and certificate per process (docs/guide/launch.md, "Trust").

:func:`issue` makes, with ``cryptography``, a fresh authority and one
certificate per role (``plant``, ``agent-<i>``, ``observer``; the common name
says the role, which :mod:`etswarm.wire.acl` matches), one folder per role, each
private to its owner (folders 0700, files 0600)::

    DIR/<role>/ca.pem                       the authority's certificate (its key is never written)
    DIR/<role>/<role>.pem DIR/<role>/<role>.key

A process takes ``--credentials DIR/<role>``, its own folder, which must hold
its own pair and no other private key (:func:`check`): a process never holds
another's identity. :func:`tls` is the Zenoh configuration of its links (TLS
with mutual authentication, the peer's name not checked against the endpoint:
a peer is known by its certificate's common name). :func:`observer_session`
writes the JSON5 session file an observer opens with ``zenoh.Config.from_file``.

A launch's credentials live in a private directory (:func:`private_dir`) whose
``.owner`` names the launcher; a process whose launcher died removes the
launch's directory on the way out (:func:`orphaned`, :func:`remove_own`).
"""

from __future__ import annotations

import datetime
import ipaddress
import json
import os
import shutil
import stat
import tempfile
from pathlib import Path

VALID_DAYS = 7  # a run's certificates expire: they name nothing beyond the run
DEFAULT_HOSTS = ("127.0.0.1", "localhost")


PRIVATE_PREFIX = "etswarm-credentials-"
OWNER = ".owner"  # in a run's private directory: the pid of the launcher that removes it at the end


def _base() -> Path:
    return Path(os.environ.get("XDG_RUNTIME_DIR") or tempfile.gettempdir())


def private_dir(prefix: str = PRIVATE_PREFIX, *, owned: bool = True) -> Path:
    """A fresh directory only its owner can enter (0700), outside any run folder; ``owned``: naming this
    process as the one that removes it (:func:`cleanup`, or the run's processes, remove it if that process is
    gone without doing so). Credentials the user keeps are not owned."""
    d = Path(tempfile.mkdtemp(prefix=prefix, dir=_base()))
    if owned:
        (d / OWNER).write_text(str(os.getpid()))
    return d


def _owner_gone(run_dir: Path) -> bool:
    try:
        pid = int((run_dir / OWNER).read_text())
    except (OSError, ValueError):
        return False  # no owner: kept credentials, or the user's own
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except PermissionError:
        return False
    return _zombie(pid)  # killed, not yet reaped by its parent: gone all the same


def _zombie(pid: int) -> bool:
    try:
        stat_line = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat_line.rsplit(")", 1)[-1].split()[:1] == ["Z"]


def orphaned(role_dir) -> bool:
    """Whether ``role_dir`` (a process's own folder) belongs to a launch whose launcher is gone without
    removing it: then the process removes it as it leaves (:func:`remove_own`)."""
    return _owner_gone(Path(role_dir).resolve().parent)


def remove_own(role_dir, *, whole_run: bool = False) -> bool:
    """A process of an orphaned launch removes its own folder (``whole_run``: the launch's whole directory,
    every role's folder in it: the processes that still run hold their keys in their sessions already);
    False, and nothing removed, when the launch is not orphaned."""
    d = Path(role_dir).resolve()
    if not _owner_gone(d.parent):
        return False
    shutil.rmtree(d.parent if whole_run else d, ignore_errors=True)
    return True


def keep(cred_dir) -> None:
    """The user keeps this run's credentials: :func:`cleanup` leaves them alone."""
    (Path(cred_dir) / OWNER).unlink(missing_ok=True)


def cleanup() -> list[str]:
    """Remove the private credential directories whose launcher is gone without removing them (killed);
    returns their paths. Directories without an owner (kept ones) are left alone."""
    removed = []
    for d in _base().glob(PRIVATE_PREFIX + "*"):
        if _owner_gone(d):
            shutil.rmtree(d, ignore_errors=True)
            removed.append(str(d))
    return removed


def issue(out_dir, roles, *, hosts=DEFAULT_HOSTS) -> Path:
    """Write a fresh authority's certificate and a certificate and key for each role into ``out_dir``, one
    folder per role (``out_dir/<role>/``, see the module's docstring).

    ``hosts``: names and addresses the certificates are also valid for (their subject alternative names).
    """
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    os.chmod(out, stat.S_IRWXU)
    now = datetime.datetime.now(datetime.timezone.utc)
    start, end = now - datetime.timedelta(minutes=10), now + datetime.timedelta(days=VALID_DAYS)

    def name(cn):
        return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "etswarm"),
                          x509.NameAttribute(NameOID.COMMON_NAME, cn)])

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca = (x509.CertificateBuilder().subject_name(name("etswarm run authority")).issuer_name(name("etswarm run authority"))
          .public_key(ca_key.public_key()).serial_number(x509.random_serial_number())
          .not_valid_before(start).not_valid_after(end)
          .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
          .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                       content_commitment=False, key_encipherment=False, data_encipherment=False,
                                       key_agreement=False, encipher_only=False, decipher_only=False), critical=True)
          .sign(ca_key, hashes.SHA256()))
    ca_pem = ca.public_bytes(serialization.Encoding.PEM)
    alt = [x509.IPAddress(ipaddress.ip_address(h)) if _is_ip(h) else x509.DNSName(h) for h in hosts]
    for role in roles:
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (x509.CertificateBuilder().subject_name(name(role)).issuer_name(ca.subject)
                .public_key(key.public_key()).serial_number(x509.random_serial_number())
                .not_valid_before(start).not_valid_after(end)
                .add_extension(x509.SubjectAlternativeName(alt), critical=False)
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
                               critical=False)
                .sign(ca_key, hashes.SHA256()))
        own = out / role
        own.mkdir(exist_ok=True)
        os.chmod(own, stat.S_IRWXU)
        _write(own / "ca.pem", ca_pem)
        _write(own / f"{role}.pem", cert.public_bytes(serialization.Encoding.PEM))
        _write(own / f"{role}.key", key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                                     serialization.NoEncryption()))
    return out


def _is_ip(text: str) -> bool:
    try:
        ipaddress.ip_address(text)
        return True
    except ValueError:
        return False


def _write(path: Path, data: bytes) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def check(cred_dir, role: str) -> Path:
    """``cred_dir`` as ``role``'s own credentials folder: the authority's certificate and ``role``'s pair, and
    no other private key (a process holds its own identity alone); ValueError naming what is wrong."""
    d = Path(cred_dir)
    if not d.is_dir():
        raise ValueError(f"credentials {d}: no such folder (issue them with etswarm credentials)")
    if (d / role).is_dir() and not (d / f"{role}.key").exists():
        raise ValueError(f"credentials {d}: a run's credentials; give this process its own folder, {d / role}")
    missing = [p.name for p in (d / "ca.pem", d / f"{role}.pem", d / f"{role}.key") if not p.is_file()]
    if missing:
        raise ValueError(f"credentials {d}: no {', '.join(missing)} (issue them with etswarm credentials)")
    others = sorted(str(p.relative_to(d)) for p in d.rglob("*.key") if p.name != f"{role}.key" or p.parent != d)
    if others:
        raise ValueError(f"credentials {d}: holds other identities' keys ({', '.join(others[:3])}); a process "
                         f"is given its own folder only")
    return d


def tls(cred_dir, role: str) -> dict:
    """Zenoh's ``transport/link/tls`` for ``role``: the run's authority, its own pair, mutual authentication."""
    d = check(cred_dir, role).resolve()
    return {"root_ca_certificate": str(d / "ca.pem"),
            "listen_certificate": str(d / f"{role}.pem"), "listen_private_key": str(d / f"{role}.key"),
            "connect_certificate": str(d / f"{role}.pem"), "connect_private_key": str(d / f"{role}.key"),
            "enable_mtls": True, "verify_name_on_connect": False}


def observer_session(cred_dir, endpoint: str, path) -> Path:
    """Write the JSON5 session file of an observer: peer mode, it connects to ``endpoint`` (the plant's
    observer endpoint) with the observer's identity, listens nowhere and uses no shared memory (no segment
    of its own left in ``/dev/shm``; the run's sessions never offer it)."""
    body = {"mode": "peer", "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
            "listen": {"endpoints": []},
            # an observer started before the run retries quickly, so it does not miss the run's start
            "connect": {"endpoints": [endpoint],
                        "retry": {"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 1.5}},
            # no shared memory, as in every session of the run (etswarm.wire.transport.session_config)
            "transport": {"link": {"tls": tls(cred_dir, "observer")}, "shared_memory": {"enabled": False}}}
    path = Path(path)
    path.write_text("// An observer of one etswarm run: zenoh.Config.from_file(this file), then subscribe to the\n"
                    "// run's mirror, etswarm/<run>/mirror/**.\n" + json.dumps(body, indent=2) + "\n")
    os.chmod(path, 0o600)
    return path


def role_dir(run_dir, role: str) -> Path:
    """``role``'s own folder in a run's credentials (what its process is given)."""
    return Path(run_dir) / role


def copy_role(src, dst, role: str) -> Path:
    """Copy ``role``'s own folder of the run's credentials ``src`` to the private directory ``dst``."""
    dst = Path(dst)
    dst.mkdir(parents=True, exist_ok=True)
    os.chmod(dst, stat.S_IRWXU)
    for name in ("ca.pem", f"{role}.pem", f"{role}.key"):
        if (Path(dst) / name).resolve() != (role_dir(src, role) / name).resolve():
            shutil.copy2(role_dir(src, role) / name, dst / name)
        os.chmod(dst / name, 0o600)
    return dst


def remove(cred_dir) -> None:
    shutil.rmtree(cred_dir, ignore_errors=True)
