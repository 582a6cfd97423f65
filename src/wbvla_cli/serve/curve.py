"""CURVE for a network bind: CurveZMQ encryption and public-key authentication of both ends.

The shared secret (``WBVLA_SERVE_SECRET``) authenticates messages but sends them in the clear; CURVE encrypts
the link and lets the server accept only the robots whose public keys it holds, refusing every other peer
during the handshake, before a message reaches the policy (ZeroMQ's ZAP authentication, run by pyzmq's
``ThreadAuthenticator``).

A key directory (``wbvla serve --curve-keygen DIR``), ZeroMQ certificate files::

    server.key_secret        the server's key pair           (the VLA side only)
    server.key               the server's public key         (copied to each robot)
    client.key_secret        a robot's key pair              (that robot only)
    authorized/client.key    the robots' public keys the server accepts (one file per robot)

Both sides name the directory with ``--curve DIR`` or ``WBVLA_SERVE_CURVE=DIR``. Imports pyzmq only.
"""

from __future__ import annotations

import os
from pathlib import Path

import zmq

CURVE_ENV = "WBVLA_SERVE_CURVE"


def curve_from_env() -> Path | None:
    s = os.environ.get(CURVE_ENV, "")
    return Path(s) if s else None


def _need(path: Path, what: str) -> Path:
    from wbvla_cli.errors import ConfigError

    if not path.is_file():
        raise ConfigError(
            f"CURVE: {path} not found ({what}); make a key directory with wbvla serve --curve-keygen DIR"
        )
    return path


def available() -> bool:
    return bool(zmq.has("curve"))


def keygen(directory: str | Path) -> dict[str, str]:
    """Create a server key pair, one client key pair and the server's list of accepted clients in ``directory``
    (refused when it already holds keys: a key is never overwritten)."""
    import zmq.auth

    from wbvla_cli.errors import ConfigError

    d = Path(directory)
    if not available():
        raise ConfigError("this pyzmq's libzmq has no CURVE support")
    if any((d / f).exists() for f in ("server.key", "server.key_secret", "client.key", "client.key_secret")):
        raise ConfigError(f"{d} already holds CURVE keys; give an empty or new directory")
    d.mkdir(parents=True, exist_ok=True)
    zmq.auth.create_certificates(str(d), "server")
    zmq.auth.create_certificates(str(d), "client")
    for f in ("server.key_secret", "client.key_secret"):
        os.chmod(d / f, 0o600)
    (d / "authorized").mkdir(exist_ok=True)
    (d / "authorized" / "client.key").write_bytes((d / "client.key").read_bytes())
    return {"directory": str(d), "server_secret": str(d / "server.key_secret"), "server_public": str(d / "server.key"),
            "client_secret": str(d / "client.key_secret"), "authorized": str(d / "authorized")}  # fmt: skip


class ServerCurve:
    """The server's half: its key pair on the socket and an authenticator accepting the authorized keys."""

    def __init__(self, ctx: zmq.Context, directory: str | Path):
        import zmq.auth
        from zmq.auth.thread import ThreadAuthenticator

        from wbvla_cli.errors import ConfigError

        d = Path(directory)
        if not available():
            raise ConfigError("this pyzmq's libzmq has no CURVE support")
        self.public, secret = zmq.auth.load_certificate(
            str(_need(d / "server.key_secret", "the server's key pair"))
        )
        if secret is None:
            raise ConfigError(f"CURVE: {d / 'server.key_secret'} holds no secret key")
        self.secret = secret
        allowed = d / "authorized"
        if not allowed.is_dir() or not any(allowed.glob("*.key")):
            raise ConfigError(f"CURVE: {allowed} holds no client public keys (*.key): no robot could connect")
        self.auth = ThreadAuthenticator(ctx)
        self.auth.start()
        self.auth.configure_curve(domain="*", location=str(allowed))

    def apply(self, sock: zmq.Socket) -> None:
        sock.curve_secretkey = self.secret
        sock.curve_publickey = self.public
        sock.curve_server = True

    def stop(self) -> None:
        self.auth.stop()


def apply_client(sock: zmq.Socket, directory: str | os.PathLike) -> None:
    """The client's half: its key pair and the server's public key on the socket (before connect)."""
    import zmq.auth

    from wbvla_cli.errors import ConfigError

    d = Path(directory)
    public, secret = zmq.auth.load_certificate(str(_need(d / "client.key_secret", "this robot's key pair")))
    server_public, _ = zmq.auth.load_certificate(str(_need(d / "server.key", "the server's public key")))
    if secret is None:
        raise ConfigError(f"CURVE: {d / 'client.key_secret'} holds no secret key")
    sock.curve_secretkey = secret
    sock.curve_publickey = public
    sock.curve_serverkey = server_public
