"""Peak memory of one 49 x 101 x 99 x 99 SeReNet patch stays far below the 1.5 GB the issue allows
(the network streams through depth). A property of the code, not a timing; skipped under sanitizers,
whose shadow memory inflates the RSS."""
import os
import re
import subprocess

import pytest


@pytest.mark.skipif(bool(os.environ.get("SLFM_SANITIZED")), reason="sanitizers inflate RSS")
def test_peak_rss_of_one_patch():
    r = subprocess.run([os.environ["SLFM_BIN"], "bench", "serenet", "--depth", "101", "--size", "99", "--repeats", "1",
                        "--no-peak"], capture_output=True, text=True, check=True)
    rss = float(re.search(r"peak RSS (\d+) MB", r.stdout).group(1))
    assert 0 < rss <= 1500, r.stdout
