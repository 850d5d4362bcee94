"""ZeroMQ CURVE on the bridge's link: keys, the hosts the bridge lets in, the host's options.

The myRIO's Ethernet-over-USB and a lab's network are shared: without CURVE any process that
reaches the bridge's port can set pressures. With CURVE (libzmq's CurveZMQ, via pyzmq) every
connection is encrypted, the bridge accepts only the hosts whose public keys its configuration
lists, and the host pins the bridge's public key, so neither side talks to an impostor. The
serial link stays as it is: a cable is its own authentication.

Keys are pyzmq's certificate files (``zmq.auth``): ``NAME.key`` holds the public key (40 Z85
characters), ``NAME.key_secret`` both keys and is written 0600. ``python -m br2bridge keys
FOLDER --name bridge`` (on the myRIO) and ``--name host`` (on the host) make them; the public
key is printed, to be pasted into the other side's configuration (PROTOCOL.md section 11).

A refused connection is logged on the bridge's stderr (at most one line a second per cause,
with a count of the others): a host whose key is not allowed (the ZAP handler's callback) and a
handshake that failed (a host without CURVE, or one that pinned another bridge key).
"""

from __future__ import annotations

import os
import stat
import sys
import threading
import time

KEY_CHARS = 40
"""A CURVE key in Z85 is 40 characters (32 bytes)."""

MAX_KEY_FILE_BYTES = 4096
"""A certificate file is ~300 bytes: a bigger one is not a key file."""


class CurveError(ValueError):
    """A key or key file the link cannot use; the message names it and why."""


def check_public_key(text, where: str) -> bytes:
    """The Z85 public key ``text`` as bytes, or CurveError naming ``where``."""
    import zmq.utils.z85 as z85
    if not isinstance(text, str) or len(text) != KEY_CHARS:
        raise CurveError("%s must be a CURVE public key of %d Z85 characters (the line "
                         "`br2bridge keys` printed), got %r" % (where, KEY_CHARS, text))
    try:
        z85.decode(text.encode("ascii"))
    except (ValueError, UnicodeEncodeError, KeyError):
        raise CurveError("%s = %r is not Z85 (the characters `br2bridge keys` prints)"
                         % (where, text)) from None
    return text.encode("ascii")


def load_key_pair(path, where: str) -> tuple:
    """(public, secret) Z85 bytes of a ``.key_secret`` file, or CurveError naming ``where``.

    The file must be a regular file, not readable by group or others (it is the identity of
    the machine holding it), at most a few KB, with both keys in it."""
    import zmq.auth
    try:
        info = os.stat(path)
    except OSError as exc:
        raise CurveError("%s = %s: %s" % (where, path, exc.strerror)) from None
    if not stat.S_ISREG(info.st_mode):
        raise CurveError("%s = %s is not a regular file" % (where, path))
    if info.st_size > MAX_KEY_FILE_BYTES:
        raise CurveError("%s = %s has %d bytes: not a key file (at most %d)"
                         % (where, path, info.st_size, MAX_KEY_FILE_BYTES))
    if info.st_mode & 0o077:
        raise CurveError("%s = %s is readable by others (mode %04o): it is a secret key; "
                         "chmod 600 it" % (where, path, stat.S_IMODE(info.st_mode)))
    try:
        public, secret = zmq.auth.load_certificate(path)
    except (OSError, ValueError) as exc:
        raise CurveError("%s = %s: not a key file (%s)" % (where, path, exc)) from None
    if secret is None:
        raise CurveError("%s = %s holds only a public key: give the .key_secret file that "
                         "`br2bridge keys` wrote" % (where, path))
    return public, secret


def make_keys(folder, name: str) -> tuple:
    """Write ``NAME.key`` and ``NAME.key_secret`` (0600) in ``folder``; refuse to replace one
    (a replaced key locks out every side that pinned or allowed the old one). Returns the
    (public file, secret file, public key) triple."""
    import zmq.auth
    if not name or os.sep in name or name.startswith("."):
        raise CurveError("keys: --name must be a plain file name, got %r" % name)
    os.makedirs(folder, mode=0o700, exist_ok=True)
    for suffix in (".key", ".key_secret"):
        if os.path.exists(os.path.join(folder, name + suffix)):
            raise CurveError("keys: %s already exists: a new key would lock out whoever "
                             "pinned the old one; remove it first if that is what you want"
                             % os.path.join(folder, name + suffix))
    old = os.umask(0o077)
    try:
        public_file, secret_file = zmq.auth.create_certificates(folder, name)
    finally:
        os.umask(old)
    os.chmod(secret_file, 0o600)
    public, _ = zmq.auth.load_certificate(public_file)
    return public_file, secret_file, public.decode("ascii")


class ClientKeys:
    """The host's side: the bridge's pinned public key and the host's own key pair."""

    def __init__(self, bridge_key: bytes, public: bytes, secret: bytes):
        self.bridge_key = bridge_key
        self.public = public
        self.secret = secret

    def secure(self, sock) -> None:
        """Make ``sock`` (before it connects) a CURVE client that trusts only the bridge."""
        sock.curve_serverkey = self.bridge_key
        sock.curve_publickey = self.public
        sock.curve_secretkey = self.secret

    def __repr__(self) -> str:           # never the secret, in a log or a traceback
        return "ClientKeys(bridge_key=%r, public=%r)" % (self.bridge_key, self.public)


HANDSHAKE_FAILURES = {"NO_DETAIL": "the handshake failed",
                      "PROTOCOL": "the handshake failed (one side without CURVE, or a pinned "
                                  "bridge key that is not this bridge's)",
                      "AUTH": "the bridge refused this host's key (not in its "
                              "curve.allowed_hosts)"}
"""What a failed handshake seen on a socket's monitor means, by libzmq's event name."""


def handshake_events():
    """The monitor event mask of the failed handshakes (HANDSHAKE_FAILURES)."""
    import zmq
    return (zmq.EVENT_HANDSHAKE_FAILED_NO_DETAIL | zmq.EVENT_HANDSHAKE_FAILED_PROTOCOL |
            zmq.EVENT_HANDSHAKE_FAILED_AUTH)


def handshake_failure(monitor):
    """What the monitor saw fail last (a HANDSHAKE_FAILURES text), or None; never blocks."""
    import zmq
    from zmq.utils.monitor import recv_monitor_message
    seen = None
    while True:
        try:
            event = recv_monitor_message(monitor, zmq.NOBLOCK)
        except zmq.Again:
            return seen
        for name, text in HANDSHAKE_FAILURES.items():
            if event["event"] == getattr(zmq, "EVENT_HANDSHAKE_FAILED_" + name):
                seen = text


class _RateLimitedLog:
    """One stderr line a second per cause at most, then how many were left out."""

    def __init__(self, stream=None):
        self.stream = stream
        self.lock = threading.Lock()
        self.last = {}
        self.skipped = {}

    def __call__(self, cause: str, line: str) -> None:
        now = time.monotonic()
        with self.lock:
            if now - self.last.get(cause, -1e9) < 1.0:
                self.skipped[cause] = self.skipped.get(cause, 0) + 1
                return
            skipped, self.skipped[cause] = self.skipped.get(cause, 0), 0
            self.last[cause] = now
        more = " (and %d more since the last line)" % skipped if skipped else ""
        print("br2bridge: %s%s" % (line, more), file=self.stream or sys.stderr, flush=True)


class CurveServer:
    """The bridge's side: its key pair and the hosts it allows, applied to its sockets.

    pyzmq's ``ThreadAuthenticator`` answers libzmq's ZAP requests; its callback checks the
    connecting host's key against ``allowed_hosts`` and logs a refusal. A socket monitor on the
    ROUTER logs handshakes that failed before ZAP was asked (no CURVE, wrong bridge key)."""

    def __init__(self, public: bytes, secret: bytes, allowed_hosts, *, log=None):
        self.public = public
        self.secret = secret
        self.allowed = frozenset(allowed_hosts)
        self.log = log or _RateLimitedLog()
        self.refused = 0
        self.auth = None
        self.monitor = None

    def callback(self, domain, key: bytes) -> bool:
        """ZAP: whether the host with public ``key`` (Z85) may connect."""
        if key in self.allowed:
            return True
        self.refused += 1
        self.log("denied", "refused a host whose CURVE key %s is not in curve.allowed_hosts"
                 % key.decode("ascii", "replace"))
        return False

    def start(self, context) -> None:
        from zmq.auth.thread import ThreadAuthenticator
        self.auth = ThreadAuthenticator(context)
        self.auth.start()
        self.auth.configure_curve_callback(domain="*", credentials_provider=self)

    def secure(self, sock) -> None:
        """Make ``sock`` (before it binds) a CURVE server with the bridge's keys."""
        sock.curve_secretkey = self.secret
        sock.curve_publickey = self.public
        sock.curve_server = True

    def watch(self, sock):
        """A monitor socket of ``sock``'s failed handshakes, to poll and ``read``."""
        self.monitor = sock.get_monitor_socket(handshake_events())
        return self.monitor

    def read(self) -> None:
        """Log the failed handshakes the monitor has seen (never blocks)."""
        import zmq
        from zmq.utils.monitor import recv_monitor_message
        while True:
            try:
                event = recv_monitor_message(self.monitor, zmq.NOBLOCK)
            except zmq.Again:
                return
            if event["event"] == zmq.EVENT_HANDSHAKE_FAILED_AUTH:
                continue                  # the callback said why
            self.refused += 1
            self.log("handshake", "refused a connection on %s: the CURVE handshake failed "
                     "(a host without CURVE, or one that pinned another bridge key)"
                     % event["endpoint"].decode("utf-8", "replace"))

    def close(self) -> None:
        if self.monitor is not None:
            self.monitor.close(0)
        if self.auth is not None:
            self.auth.stop()


def server_from_config(curve: dict, where: str = "config: curve") -> CurveServer:
    """The CurveServer of the configuration's ``curve`` table (raises CurveError)."""
    import zmq
    if not isinstance(curve, dict):
        raise CurveError("%s must be an object {secret_key_file, allowed_hosts}" % where)
    unknown = set(curve) - {"secret_key_file", "allowed_hosts"}
    if unknown:
        raise CurveError("%s: unknown field(s) %s" % (where, ", ".join(sorted(unknown))))
    if not zmq.has("curve"):
        raise CurveError("%s: this libzmq was built without CURVE (zmq.has('curve') is "
                         "False): install a pyzmq wheel, which bundles it" % where)
    if "secret_key_file" not in curve:
        raise CurveError("%s.secret_key_file is required (the bridge's .key_secret)" % where)
    public, secret = load_key_pair(curve["secret_key_file"], where + ".secret_key_file")
    hosts = curve.get("allowed_hosts")
    if not isinstance(hosts, list) or not hosts:
        raise CurveError("%s.allowed_hosts must list at least one host's public key (else "
                         "no host could connect)" % where)
    allowed = [check_public_key(k, "%s.allowed_hosts[%d]" % (where, i))
               for i, k in enumerate(hosts)]
    return CurveServer(public, secret, allowed)
