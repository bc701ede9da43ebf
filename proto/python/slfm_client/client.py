"""The slfmd API client. See the package docstring and proto/python/README.md."""
import http.client
import io
import json
import socket
import struct
import time
import urllib.parse
from dataclasses import dataclass, field

import numpy as np


class SlfmError(Exception):
    """An error reply: HTTP status, the API's error code, its message and the offending field."""

    def __init__(self, status, code, message, field=None):
        super().__init__(f"{status} {code}: {message}" + (f" (field {field})" if field else ""))
        self.status, self.code, self.message, self.field = status, code, message, field


@dataclass
class Event:
    type: str          # "volume-ready", "state-change", "error"
    id: int
    data: dict


@dataclass
class Volume:
    id: int
    data: np.ndarray   # float32, axes Z, Y, X
    voxel_um: tuple    # (z, y, x) micrometres
    mode: str
    metadata: dict = field(default_factory=dict)
    latency_ms: float = 0.0


def _parse_raw(body):
    if body[:8] != b"SLFMRAW1":
        raise ValueError("not an slfm raw volume")
    (hlen,) = struct.unpack("<I", body[8:12])
    header = json.loads(body[12:12 + hlen])
    shape = tuple(header["shape"])
    data = np.frombuffer(body, dtype="<f4", offset=12 + hlen, count=int(np.prod(shape))).reshape(shape)
    return header, data


class Client:
    """One slfmd server. token / token_file: the bearer token (needed for actions, and for everything
    when the server listens beyond loopback)."""

    def __init__(self, url="http://127.0.0.1:8080", token=None, token_file=None, timeout=30.0):
        u = urllib.parse.urlsplit(url)
        if u.scheme != "http" or not u.hostname:
            raise ValueError(f"url {url!r}: expected http://host:port")
        self.host, self.port = u.hostname, u.port or 80
        self.base = u.path.rstrip("/")
        if token is None and token_file:
            with open(token_file) as f:
                token = f.read().strip()
        self.token = token
        self.timeout = timeout

    # ---- plumbing ----
    def _connection(self, timeout=None):
        return http.client.HTTPConnection(self.host, self.port, timeout=timeout or self.timeout)

    def _headers(self, extra=None):
        h = {"Accept": "*/*"}
        if self.token:
            h["Authorization"] = "Bearer " + self.token
        h.update(extra or {})
        return h

    def request(self, method, path, body=None, content_type=None, query=None):
        """Sends one request; returns (status, headers, body bytes). Raises SlfmError for >= 400."""
        if query:
            path += "?" + urllib.parse.urlencode({k: v for k, v in query.items() if v is not None})
        extra = {"Content-Type": content_type} if content_type else {}
        conn = self._connection()
        try:
            conn.request(method, self.base + path, body=body, headers=self._headers(extra))
            r = conn.getresponse()
            data = r.read()
            status, headers = r.status, dict(r.getheaders())
        finally:
            conn.close()
        if status >= 400:
            try:
                e = json.loads(data)["error"]
                raise SlfmError(status, e.get("code"), e.get("message"), e.get("field"))
            except (ValueError, KeyError, TypeError):
                raise SlfmError(status, "http_error", data[:200].decode("utf-8", "replace")) from None
        return status, headers, data

    def _json(self, method, path, payload=None, query=None):
        body = json.dumps(payload).encode() if payload is not None else None
        _, _, data = self.request(method, path, body, "application/json" if body is not None else None, query)
        return json.loads(data)

    # ---- the API ----
    def status(self):
        return self._json("GET", "/api/v1/status")

    def config(self):
        return self._json("GET", "/api/v1/config")

    def put_config(self, patch):
        """Validates and applies `patch` atomically; returns the configuration now running."""
        return self._json("PUT", "/api/v1/config", patch)

    def start(self, mode="serenet", rl_iterations=None, frames=None, duration_s=None, record=False):
        req = {"mode": mode, "record": record}
        for k, v in (("rl_iterations", rl_iterations), ("frames", frames), ("duration_s", duration_s)):
            if v is not None:
                req[k] = v
        return self._json("POST", "/api/v1/acquisition/start", req)

    def stop(self):
        return self._json("POST", "/api/v1/acquisition/stop", {})

    def wait_state(self, states, timeout=10.0):
        """Polls status until its state is one of `states`; returns the status."""
        states = {states} if isinstance(states, str) else set(states)
        deadline = time.monotonic() + timeout
        while True:
            s = self.status()
            if s["state"] in states:
                return s
            if time.monotonic() > deadline:
                raise TimeoutError(f"state stayed {s['state']!r}, wanted {sorted(states)}")
            time.sleep(0.05)

    def volumes(self, since=0, limit=100):
        """Index entries of the retained volumes with id > since, oldest first."""
        return self._json("GET", "/api/v1/volumes", query={"since": since, "limit": limit})["volumes"]

    def volume(self, volume_id, format="raw"):
        """Fetches one volume as a Volume (data: float32 Z, Y, X). format: raw, npy or ome-tiff."""
        _, _, body = self.request("GET", f"/api/v1/volumes/{volume_id}", query={"format": format})
        if format == "raw":
            h, data = _parse_raw(body)
            return Volume(h["id"], data, tuple(h["voxel_um"]), h["mode"], h.get("metadata", {}), h["latency_ms"])
        entry = next((v for v in self.volumes(since=volume_id - 1, limit=1) if v["id"] == volume_id), None)
        if format == "npy":
            data = np.load(io.BytesIO(body), allow_pickle=False)
        else:
            import tifffile
            data = tifffile.imread(io.BytesIO(body))
            if data.ndim == 2:
                data = data[np.newaxis]
        if entry is None:
            return Volume(volume_id, data, (0.0, 0.0, 0.0), "", {})
        return Volume(volume_id, data, tuple(entry["voxel_um"]), entry["mode"], entry["metadata"], entry["latency_ms"])

    def mip_png(self, volume_id, axis="xy", lo=None, hi=None):
        """The maximum-intensity projection as PNG bytes (8-bit, percentile contrast)."""
        return self.request("GET", f"/api/v1/volumes/{volume_id}/mip.png",
                            query={"axis": axis, "lo": lo, "hi": hi})[2]

    def latest_frame_png(self, max_side=None):
        return self.request("GET", "/api/v1/frames/latest.png", query={"max_side": max_side})[2]

    def metrics(self):
        return self.request("GET", "/metrics")[2].decode()

    def modes(self):
        return self._json("GET", "/api/v1/modes")

    def job(self, job_id):
        return self._json("GET", f"/api/v1/reconstruct/{job_id}")

    def reconstruct(self, light_field, mode="serenet", kind="auto", rl_iterations=None, timeout=60.0):
        """Uploads a light field (a TIFF path, TIFF bytes, or an array [pages, h, w]) and returns the
        reconstructed Volume(s) once the job is done."""
        if isinstance(light_field, (bytes, bytearray)):
            body = bytes(light_field)
        elif isinstance(light_field, str):
            with open(light_field, "rb") as f:
                body = f.read()
        else:
            import tifffile
            buf = io.BytesIO()
            tifffile.imwrite(buf, np.asarray(light_field), photometric="minisblack")
            body = buf.getvalue()
        _, _, data = self.request("POST", "/api/v1/reconstruct", body, "image/tiff",
                                  {"mode": mode, "kind": kind, "rl_iterations": rl_iterations})
        job_id = json.loads(data)["job"]
        deadline = time.monotonic() + timeout
        while True:
            j = self.job(job_id)
            if j["state"] == "done":
                return [self.volume(v) for v in j["volume_ids"]]
            if j["state"] == "failed":
                raise SlfmError(500, "job_failed", j.get("message", "reconstruction failed"))
            if time.monotonic() > deadline:
                raise TimeoutError(f"job {job_id} still {j['state']}")
            time.sleep(0.05)

    def events(self, timeout=None, last_event_id=None):
        """Yields Events from the event stream until `timeout` seconds have passed (None: forever)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        conn = self._connection(timeout=1.0)
        headers = self._headers({"Accept": "text/event-stream"})
        if last_event_id:
            headers["Last-Event-ID"] = str(last_event_id)
        try:
            conn.request("GET", self.base + "/api/v1/events", headers=headers)
            sock = conn.sock   # the response takes it over from the connection
            r = conn.getresponse()
            if r.status != 200:
                e = json.loads(r.read()).get("error", {})
                raise SlfmError(r.status, e.get("code"), e.get("message"))
            etype, data, eid = "message", [], 0
            while True:
                # The timeout is what is left of the caller's; on expiry the stream is abandoned
                # (a read cut short inside a chunk cannot be resumed).
                if deadline is not None:
                    left = deadline - time.monotonic()
                    if left <= 0:
                        return
                    sock.settimeout(left)
                else:
                    sock.settimeout(None)
                try:
                    raw = r.readline()
                except (socket.timeout, TimeoutError):
                    return
                if not raw:
                    return
                line = raw.decode("utf-8").rstrip("\r\n")
                if line == "":
                    if data:
                        yield Event(etype, eid, json.loads("\n".join(data)))
                    etype, data = "message", []
                elif line.startswith(":"):
                    continue
                else:
                    k, _, v = line.partition(":")
                    v = v[1:] if v.startswith(" ") else v
                    if k == "event":
                        etype = v
                    elif k == "data":
                        data.append(v)
                    elif k == "id":
                        eid = int(v)
        finally:
            conn.close()

    def new_volumes(self, count=None, timeout=None, format="raw"):
        """Yields each new volume (as a Volume) as the event stream announces it: `count` of them, or
        until `timeout` seconds have passed."""
        n = 0
        for ev in self.events(timeout=timeout):
            if ev.type == "volume-ready":
                yield self.volume(ev.data["id"], format=format)
                n += 1
                if count is not None and n >= count:
                    return
