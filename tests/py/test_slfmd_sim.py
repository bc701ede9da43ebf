"""`slfmd --sim` as the README's first command runs it (shipped defaults, a smaller field to keep the test
short): it acquires at once, in mode auto (SeReNet when the shipped model is installed, else
Richardson-Lucy), the PSFs are generated into the state directory with progress in the status and the
log, volumes flow and update, the status (also while preparing) validates against proto/openapi.json,
a fetched volume (read by tifffile) is finite, its xy projection follows the simulator's ground truth,
and SIGTERM stops it cleanly (exit 0)."""
import json
import os
import signal
import stat
import subprocess
import time
import urllib.request

import jsonschema
import numpy as np
import tifffile

SLFMD = os.environ["SLFMD_BIN"]
SRC = os.environ["SLFM_SOURCE_ROOT"]
LENSLETS = 7


def get(port, path, token, raw=False, put=None):
    req = urllib.request.Request(f"http://127.0.0.1:{port}/api/v1{path}",
                                 data=json.dumps(put).encode() if put is not None else None,
                                 method="PUT" if put is not None else "GET",
                                 headers={"Authorization": f"Bearer {token}", "Content-Type": "application/json"})
    with urllib.request.urlopen(req, timeout=20) as r:
        return r.read() if raw else json.load(r)


def expected_auto(shipped_model, target, rl_iters):
    """Mode auto's pick, computed here from the shipped speed/accuracy table (daemon/model_files.h): the
    fastest mode slfmd can run (SeReNet with a model, RL at its iteration count) meeting the MS-SSIM
    target, else the best of them; without a table SeReNet when a model ships, else RL."""
    tp = os.path.join(SRC, "models", "trade-63x-1.4.json")
    if not os.path.exists(tp):
        return "serenet" if shipped_model else "rl", None
    rows = [m for m in json.load(open(tp))["modes"]
            if (m["mode"] == "serenet" and shipped_model) or m["mode"] == f"rl-{rl_iters}"]
    ok = [m for m in rows if m["ms_ssim"] >= target]
    pick = min(ok, key=lambda m: (m["seconds"], -m["ms_ssim"])) if ok else max(rows, key=lambda m: m["ms_ssim"])
    return ("serenet" if pick["mode"] == "serenet" else "rl"), pick["mode"]


def wait_for_motion(port, token, since, want, timeout=90):
    """Polls /volumes after id `since` until a volume's motion stage reports `want` (or the timeout);
    returns the last id seen and the last motion note."""
    motion = None
    t0 = time.time()
    while time.time() - t0 < timeout and motion != want:
        for v in get(port, f"/volumes?since={since}", token)["volumes"]:
            since = max(since, v["id"])
            motion = v["metadata"]["stages"]["motion"]
        time.sleep(0.2)
    return since, motion


def test_sim_defaults_volumes_flow(tmp_path):
    state = str(tmp_path / "state")
    cfg = {"state_dir": state, "listen": "127.0.0.1:0", "sim": {"lenslets": LENSLETS, "cycles": 2},
           "acquisition": {"rl_iterations": 3}}
    path = str(tmp_path / "slfmd.json")
    with open(path, "w") as f:
        json.dump(cfg, f)
    logpath = str(tmp_path / "log.txt")
    env = dict(os.environ)
    env.pop("SLFM_MODELS_DIR", None)
    log = open(logpath, "w")
    p = subprocess.Popen([SLFMD, "--sim", "--config", path], stderr=log, stdout=log, env=env)
    try:
        port = None
        t0 = time.time()
        while time.time() - t0 < 120 and not port and p.poll() is None:
            time.sleep(0.1)
            for line in open(logpath):
                if "listening on http://127.0.0.1:" in line:
                    port = int(line.split("127.0.0.1:")[1].split("/")[0])
        assert port, open(logpath).read()
        token = open(os.path.join(state, "token")).read().strip()
        assert stat.S_IMODE(os.stat(os.path.join(state, "token")).st_mode) == 0o600
        shipped = os.path.exists(os.path.join(SRC, "models", "serenet-63x-1.4.safetensors"))
        target = get(port, "/config", token)["acquisition"]["auto_target_ms_ssim"]
        want, want_row = expected_auto(shipped, target, 3)
        spec = json.load(open(os.path.join(SRC, "proto", "openapi.json")))
        modes = get(port, "/modes", token)
        mschema = dict(spec["components"]["schemas"]["Modes"])
        mschema["components"] = spec["components"]
        jsonschema.validate(modes, mschema)
        assert modes["auto"]["runs"] == want and modes["auto"]["pick"] == want_row, modes["auto"]
        assert modes["measured"] is (want_row is not None)
        st = get(port, "/status", token)
        assert st["simulated"] and st["state"] in ("starting", "acquiring"), st["state"]
        spec = json.load(open(os.path.join(SRC, "proto", "openapi.json")))
        schema = dict(spec["components"]["schemas"]["Status"])
        schema["components"] = spec["components"]
        ids, preparing = [], []
        t0 = time.time()
        while time.time() - t0 < 120 and len(set(ids)) < 2:
            st = get(port, "/status", token)
            assert st["state"] in ("starting", "acquiring"), (st["state"], st["reason"])
            if not ids or st["state"] == "starting":
                jsonschema.validate(st, schema)  # while preparing, and once acquiring
            if st["state"] == "starting" and "preparing the simulated sample" in st["reason"]:
                preparing.append(st["reason"])
            for name, s in st["pipeline"]["stages"].items():
                if s["state"] == "preparing":
                    preparing.append(f"{name}: {s['progress']}")
            if st["last_volume_id"]:
                ids.append(st["last_volume_id"])
            time.sleep(0.2)
        assert len(set(ids)) >= 2, (st["pipeline"], open(logpath).read())
        # The first run's cost is visible in the status while it lasts (the sample's PSF and cycles).
        assert any("PSF of all 169 views" in p for p in preparing), preparing
        assert st["state"] == "acquiring"
        assert st["mode"] == want
        stages = st["pipeline"]["stages"]
        if not shipped:
            assert stages["reconstruct_serenet"]["state"] == "unavailable"
            assert "serenet-63x-1.4.safetensors" in stages["reconstruct_serenet"]["reason"]
        vid = ids[-1]
        index = get(port, f"/volumes?since={vid - 1}", token)
        meta = [v for v in index["volumes"] if v["id"] == vid][0]["metadata"]
        assert meta["mode"] == want
        assert meta["psf"].startswith(os.path.join(state, "psf") + "/")
        vol = tifffile.imread(__import__("io").BytesIO(get(port, f"/volumes/{vid}", token, raw=True)))
        n = LENSLETS * 13
        assert vol.shape == (21, n, n), vol.shape
        assert np.isfinite(vol).all() and vol.max() > 0
        gt = tifffile.imread(os.path.join(state, "sim", "gt.tif"))
        assert gt.shape == vol.shape
        r = np.corrcoef(vol.max(0).ravel(), gt.max(0).ravel())[0, 1]
        print(f"mode {want}: xy-MIP correlation with the ground truth {r:.3f}")
        if want == "rl":
            assert r > 0.5, r
        assert meta["stages"]["motion"].startswith("not applied: off")  # --sim's default
        text = open(logpath).read()
        assert "sim: PSF: light field" in text and "PSF generated" in text
        # Pipeline settings apply to the running acquisition: classic motion correction on.
        assert get(port, "/config", token, put={"pipeline": {"motion": "tw"}})["pipeline"]["motion"] == "tw"
        since, motion = wait_for_motion(port, token, vid, "tw")
        assert motion == "tw", motion
        # Adaptive TW (r per pixel from the views, no model), switched on live as well.
        assert get(port, "/config", token, put={"pipeline": {"motion": "adaptive"}})["pipeline"]["motion"] == "adaptive"
        since, motion = wait_for_motion(port, token, since, "adaptive")
        assert motion == "adaptive", motion
        # Compensation alone (no fusion), likewise.
        assert get(port, "/config", token, put={"pipeline": {"motion": "compensate"}})["pipeline"]["motion"] == \
            "compensate"
        since, motion = wait_for_motion(port, token, since, "compensate")
        assert motion == "compensate", motion
        # Flow compensation alone, likewise.
        assert get(port, "/config", token, put={"pipeline": {"motion": "flow"}})["pipeline"]["motion"] == "flow"
        since, motion = wait_for_motion(port, token, since, "flow")
        assert motion == "flow", motion
    finally:
        p.send_signal(signal.SIGTERM)
        rc = p.wait(timeout=60)
        log.close()
    assert rc == 0, open(logpath).read()
    assert "stopped" in open(logpath).read().splitlines()[-1]
