"""Shared by the HTTP tests: start `slfm serve-mock` (or use the server named by SLFM_HTTP_TARGET), send
raw requests, and check every response against proto/openapi.json as it arrives.

SLFM_HTTP_TARGET=http://127.0.0.1:8080 plus SLFM_HTTP_TOKEN_FILE=/path/to/token points the tests at a
running daemon (e.g. `slfmd --sim`) instead of the mock; tests that need the mock's own controls skip.
"""
import http.client
import json
import os
import re
import signal
import socket
import subprocess
import sys
import time

import jsonschema

ROOT = os.path.abspath(os.environ.get("SLFM_SOURCE_ROOT", os.path.join(os.path.dirname(__file__), "..", "..")))
sys.path.insert(0, os.path.join(ROOT, "proto", "python"))
with open(os.path.join(ROOT, "proto", "openapi.json")) as f:
    SPEC = json.load(f)
RESOLVER = jsonschema.RefResolver.from_schema(SPEC)
EXTERNAL = os.environ.get("SLFM_HTTP_TARGET")

# (METHOD, path template) -> set of statuses seen, for the spec-coverage check.
SEEN = {}


def _template_regex(template):
    return re.compile("^" + re.sub(r"\\\{[a-z_]+\\\}", "[^/]+", re.escape(template)) + "$")


TEMPLATES = [(t, _template_regex(t)) for t in SPEC["paths"]]


def operation_for(method, path):
    m = "get" if method == "HEAD" else method.lower()
    for t, rx in TEMPLATES:
        if rx.match(path):
            return t, SPEC["paths"][t].get(m)
    return None, None


def schema_errors(schema, value):
    v = jsonschema.Draft202012Validator(schema, resolver=RESOLVER)
    return [f"{'/'.join(map(str, e.absolute_path))}: {e.message}" for e in v.iter_errors(value)]


def check_against_spec(method, path, status, headers, body):
    """Asserts the response is one the spec documents: status, content type, JSON schema."""
    ctype = (headers.get("content-type") or "").split(";")[0].strip()
    template, op = operation_for(method, path.split("?")[0])
    if op is None:
        # Not a documented operation (unknown path or method): must still be a JSON error.
        assert status in (400, 401, 403, 404, 405), f"{method} {path}: {status} for an undocumented operation"
        errs = schema_errors({"$ref": "#/components/schemas/Error"}, json.loads(body))
        assert not errs, f"{method} {path}: error body: {errs}"
        return
    SEEN.setdefault((method if method != "HEAD" else "GET", template), set()).add(status)
    doc = op["responses"].get(str(status))
    assert doc is not None, f"{method} {template}: status {status} is not in the spec"
    content = doc.get("content")
    if not content or method == "HEAD" or status == 304:
        return
    assert ctype in content, f"{method} {template} {status}: content type {ctype!r} not in {list(content)}"
    if ctype == "application/json":
        errs = schema_errors(content[ctype]["schema"], json.loads(body))
        assert not errs, f"{method} {template} {status}: {errs[:5]}"


class Response:
    def __init__(self, status, headers, body):
        self.status, self.headers, self.body = status, headers, body

    def json(self):
        return json.loads(self.body)

    @property
    def code(self):
        return self.json()["error"]["code"]


class Server:
    """A running server: the mock started here, or an external one."""

    def __init__(self, url, token, proc=None, state_dir=None):
        self.url, self.token, self.proc, self.state_dir = url, token, proc, state_dir
        m = re.match(r"http://([^/:]+|\[[^\]]+\]):(\d+)", url)
        self.host, self.port = m.group(1).strip("[]"), int(m.group(2))

    @property
    def is_mock(self):
        return self.proc is not None

    def request(self, method, path, body=None, headers=None, token=None, host=None, validate=True, timeout=10):
        """token: None = none, True = the right one, a string = that one."""
        h = {"Host": host or f"127.0.0.1:{self.port}"}
        if token is True:
            h["Authorization"] = "Bearer " + self.token
        elif isinstance(token, str):
            h["Authorization"] = "Bearer " + token
        if isinstance(body, (dict, list)):
            body = json.dumps(body).encode()
            h["Content-Type"] = "application/json"
        h.update(headers or {})
        conn = http.client.HTTPConnection(self.host, self.port, timeout=timeout)
        try:
            conn.putrequest(method, path, skip_host=True, skip_accept_encoding=True)
            for k, v in h.items():
                if v is not None:
                    conn.putheader(k, v)
            if body is not None:
                conn.putheader("Content-Length", str(len(body)))
            conn.endheaders(body)
            r = conn.getresponse()
            data = r.read()
            resp = Response(r.status, {k.lower(): v for k, v in r.getheaders()}, data)
        finally:
            conn.close()
        if validate:
            check_against_spec(method, path, resp.status, resp.headers, resp.body)
        return resp

    def get(self, path, **kw):
        return self.request("GET", path, **kw)

    def client(self):
        from slfm_client import Client
        return Client(self.url, token=self.token)

    def stop(self):
        if self.proc and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            rc = self.proc.wait(timeout=20)
            assert rc == 0, f"serve-mock exited with {rc}: {self.proc.stderr.read()}"
        return self.proc.stderr.read() if self.proc else ""


def start_mock(tmpdir, *args, config=None):
    """Starts `slfm serve-mock` on an ephemeral port; returns a Server once it answers."""
    state = os.path.join(str(tmpdir), "state")
    port_file = os.path.join(str(tmpdir), "port")
    if os.path.exists(port_file):
        os.unlink(port_file)
    cmd = [os.environ["SLFM_BIN"], "serve-mock", "--port", "0", "--port-file", port_file, "--state-dir", state,
           "--heartbeat-ms", "300", "--config", json.dumps(config or {"acquisition": {"rate_hz": 10}}), *args]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 20
    while not os.path.exists(port_file):
        if proc.poll() is not None:
            raise RuntimeError(f"serve-mock exited with {proc.returncode}: {proc.stderr.read()}")
        if time.monotonic() > deadline:
            proc.kill()
            raise RuntimeError("serve-mock did not start")
        time.sleep(0.02)
    port = int(open(port_file).read())
    with open(os.path.join(state, "token")) as f:
        token = f.read().strip()
    return Server(f"http://127.0.0.1:{port}", token, proc, state)


def target_server(tmpdir):
    if EXTERNAL:
        token_file = os.environ.get("SLFM_HTTP_TOKEN_FILE")
        token = open(token_file).read().strip() if token_file else ""
        return Server(EXTERNAL.rstrip("/"), token)
    return start_mock(tmpdir)


def raw_exchange(port, data, timeout=5.0):
    """Sends raw bytes and returns everything the server answers until it closes (or the timeout)."""
    s = socket.create_connection(("127.0.0.1", port), timeout=timeout)
    deadline = time.monotonic() + timeout
    try:
        s.sendall(data)
        out = b""
        while time.monotonic() < deadline:
            try:
                chunk = s.recv(65536)
            except (socket.timeout, ConnectionResetError):
                break
            if not chunk:
                break
            out += chunk
        return out
    finally:
        s.close()


def render_ground_truth(shape, gt):
    """The mock's bead field from its metadata, rendered independently (numpy, whole-grid Gaussians)."""
    import numpy as np
    nz, ny, nx = shape
    z, y, x = np.meshgrid(np.arange(nz), np.arange(ny), np.arange(nx), indexing="ij")
    vol = np.full(shape, gt["background"], dtype=np.float64)
    for z0, y0, x0, a, sxy, sz in gt["beads"]:
        vol += a * np.exp(-(((x - x0) ** 2 + (y - y0) ** 2) / (2 * sxy ** 2) + (z - z0) ** 2 / (2 * sz ** 2)))
    return vol
