"""`slfm devices` on the simulated rig and Aravis's Fake camera: JSON report, counters that add up,
every simulated frame's content verified; bad addresses fail with one line naming the address."""
import json
import os
import subprocess

SLFM = os.environ["SLFM_BIN"]


def run(*args):
    return subprocess.run([SLFM, "devices", *args], capture_output=True, text=True, timeout=60)


def test_simulated_rig():
    r = run("--camera", "sim:cam", "--frames", "12", "--width", "64", "--height", "16", "--format", "Mono12",
            "--fps", "200", "--exposure-us", "500", "--galvo", "sim", "--gpio", "rig", "--fake-gpio",
            "--trigger-line", "0", "--exposure-line", "1", "--pulses", "2")
    assert r.returncode == 0, r.stderr
    rep = json.loads(r.stdout)
    cam = rep["camera"]
    assert cam["frames"] == 12 and cam["pattern_errors"] == 0
    assert cam["applied"]["format"] == "Mono12" and cam["applied"]["width"] == 64
    assert cam["payload_bytes"] == 64 * 16 * 2
    assert cam["last_id"] - cam["first_id"] + 1 == 12 + cam["counters"]["ids_missing"]
    k = cam["counters"]
    assert k["by_status"]["ok"] == k["frames"] >= 12
    assert k["frames"] + k["by_status"]["unused"] == k["slots_queued"]
    g = rep["galvo"]
    assert g["state"] == "ready" and g["steps"] == 9 and len(g["positions"]) == 9
    step = 10.0 / 32767
    for k, p in enumerate(g["positions"]):
        assert p["index"] == k
        assert abs(p["x_volts"] - 0.5 * (k % 3 - 1)) <= step
        assert abs(p["y_volts"] - 0.5 * (k // 3 - 1)) <= step
    assert rep["gpio"]["trigger_pulses"] == 2


def test_aravis_fake_camera():
    r = run("--camera", "fake:1", "--frames", "3", "--width", "64", "--height", "8", "--format", "Mono8",
            "--fps", "100", "--exposure-us", "1000")
    assert r.returncode == 0, r.stderr
    cam = json.loads(r.stdout)["camera"]
    assert cam["backend"] == "aravis" and cam["protocol"] == "Fake" and cam["model"] == "Fake"
    assert cam["frames"] == 3 and cam["counters"]["by_status"]["ok"] >= 3


def test_errors_name_the_device():
    for args, needle in [(("--camera", "gige:10.0.0.300"), "10.0.0.300"),
                         (("--camera", "sim", "--format", "Mono10"), "Mono10"),
                         (("--galvo", "usb:1209:zz01"), "zz01"),
                         (("--galvo", "usb:1209:0f0f"), "usb:1209:0f0f: not found")]:
        r = run(*args)
        assert r.returncode == 1, (args, r.stdout)
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and needle in lines[0], (args, r.stderr)
    r = run()
    assert r.returncode == 2
