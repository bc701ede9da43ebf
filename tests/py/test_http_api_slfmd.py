"""The HTTP API tests (test_http_api.py) against a running `slfmd --sim` instead of the mock: slfmd is
started idle (--no-start) on a small simulated field with an ephemeral port, test_http_api.py runs with
SLFM_HTTP_TARGET / SLFM_HTTP_TOKEN_FILE naming it (the tests that need the mock's controls skip
themselves), and slfmd must then stop cleanly on SIGTERM with nothing but 2xx/4xx answers logged."""
import json
import os
import signal
import subprocess
import sys
import time

SLFMD = os.environ["SLFMD_BIN"]
SRC = os.environ["SLFM_SOURCE_ROOT"]


def test_api_suite_against_slfmd(tmp_path):
    state = tmp_path / "state"
    cfg = {"state_dir": str(state), "listen": "127.0.0.1:0", "sim": {"lenslets": 7, "cycles": 2},
           "acquisition": {"rl_iterations": 3}}
    (tmp_path / "slfmd.json").write_text(json.dumps(cfg))
    logpath = tmp_path / "log.txt"
    env = dict(os.environ)
    env.pop("SLFM_MODELS_DIR", None)
    with open(logpath, "w") as log:
        p = subprocess.Popen([SLFMD, "--sim", "--no-start", "--config", str(tmp_path / "slfmd.json")],
                             stdout=log, stderr=log, env=env)
    try:
        port, t0 = None, time.time()
        while time.time() - t0 < 120 and not port and p.poll() is None:
            time.sleep(0.1)
            for line in open(logpath):
                if "listening on http://127.0.0.1:" in line:
                    port = int(line.split("127.0.0.1:")[1].split("/")[0])
        assert port, open(logpath).read()
        env.update(SLFM_HTTP_TARGET=f"http://127.0.0.1:{port}", SLFM_HTTP_TOKEN_FILE=str(state / "token"))
        r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-rs", "-p", "no:cacheprovider",
                            os.path.join(SRC, "tests", "py", "test_http_api.py")],
                           env=env, capture_output=True, text=True, timeout=900)
        print(r.stdout[-4000:])
        # On failure, say whether slfmd was still running and what it logged (a failure where every
        # request was refused left nothing else to go on).
        assert r.returncode == 0, (r.stdout[-8000:] + r.stderr[-2000:] +
                                   f"\nslfmd exit status now: {p.poll()} (None: running)\nslfmd log:\n" +
                                   open(logpath).read()[-6000:])
        assert " passed" in r.stdout and " failed" not in r.stdout
    finally:
        p.send_signal(signal.SIGTERM)
        rc = p.wait(timeout=60)
    assert rc == 0, open(logpath).read()
