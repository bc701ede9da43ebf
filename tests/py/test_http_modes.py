"""GET /api/v1/modes with a measured trade table (slfm serve-mock --modes trade.json): the body follows
the OpenAPI schema (every response is checked against proto/openapi.json by the support module), lists
the table's rows, and its auto pick is the fastest mode meeting the target, computed here independently;
an acquisition in mode "auto" then publishes the picked kind of volume. Bad tables are refused at start
with a one-line error naming the field."""
import json
import subprocess
import os

import pytest

import slfm_http_support as hs

ROWS = [  # mode, family, seconds, ms_ssim, moving (measured on moving samples: shown, never picked)
    ("serenet", "serenet", 0.05, 0.86, False),
    ("rl-3", "rl", 3.0, 0.88, False),
    ("rl-10", "rl", 9.0, 0.93, False),
    ("rl-30", "rl", 27.0, 0.94, False),
    ("twnet+serenet", "twnet+serenet", 0.06, 0.97, True),
]


def table():
    return {"format": "slfm-trade", "version": 1, "preset": "63x-1.4", "model_trained": True, "conditions": "test",
            "modes": [{"mode": m, "family": f, "seconds": s, "ms_ssim": q, "psnr_db": 30 + q, "peak_mb": 100.0,
                       "pareto": True, "moving": mv} for m, f, s, q, mv in ROWS]}


def pick(target):
    rows = [r for r in ROWS if not r[4]]
    ok = [r for r in rows if r[3] >= target]
    return min(ok, key=lambda r: (r[2], -r[3]))[0] if ok else max(rows, key=lambda r: r[3])[0]


@pytest.mark.parametrize("target", [0.85, 0.9])
def test_modes_table_and_auto(tmp_path, target):
    path = tmp_path / "trade.json"
    path.write_text(json.dumps(table()))
    srv = hs.start_mock(tmp_path, "--modes", str(path), "--auto-target", str(target))
    try:
        r = srv.get("/api/v1/modes")
        assert r.status == 200
        body = r.json()
        assert body["measured"] is True and body["preset"] == "63x-1.4"
        assert [m["name"] for m in body["modes"]] == [r[0] for r in ROWS]
        for m, row in zip(body["modes"], ROWS):
            assert m["latency_ms"] == pytest.approx(row[2] * 1e3)
            assert m["quality"]["ms_ssim"] == pytest.approx(row[3])
            assert m["moving"] is row[4]
        assert body["auto"]["pick"] == pick(target) and body["auto"]["met"] is True
        assert body["auto"]["target_ms_ssim"] == pytest.approx(target)
        # auto publishes the picked kind.
        client = srv.client()
        since = client.status()["last_volume_id"]
        assert srv.request("POST", "/api/v1/acquisition/start", body={"mode": "auto"}, token=True).status == 202
        kinds = set()
        for ev in client.events(timeout=20):
            if ev.type == "volume-ready" and ev.data["id"] > since:
                kinds.add(ev.data["mode"])
                if len(kinds) >= 1:
                    break
        client.stop()
        assert kinds == {"rl" if pick(target).startswith("rl") else "serenet"}
    finally:
        srv.stop()


def test_bad_table_is_refused(tmp_path):
    t = table()
    t["modes"][1]["ms_ssim"] = "high"
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(t))
    r = subprocess.run([os.environ["SLFM_BIN"], "serve-mock", "--port", "0", "--state-dir", str(tmp_path / "s"),
                        "--modes", str(path)], capture_output=True, text=True, timeout=30)
    assert r.returncode == 1
    assert "modes[1].ms_ssim" in r.stderr and str(path) in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
