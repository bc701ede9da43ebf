"""Runs every Python example of proto/python/README.md against a running server."""
import os
import re
import subprocess
import sys

import pytest

import slfm_http_support as hs

README = os.path.join(hs.ROOT, "proto", "python", "README.md")
BLOCKS = re.findall(r"```python\n(.*?)```", open(README).read(), re.S)


@pytest.fixture(scope="module")
def srv(tmp_path_factory):
    s = hs.target_server(tmp_path_factory.mktemp("readme"))
    yield s
    s.stop()


def test_readme_has_examples():
    assert len(BLOCKS) >= 4


@pytest.mark.parametrize("index", range(len(BLOCKS)))
def test_readme_example(srv, tmp_path, index):
    token_file = tmp_path / "token"
    token_file.write_text(srv.token)
    env = dict(os.environ, SLFM_URL=srv.url, SLFM_TOKEN_FILE=str(token_file),
               PYTHONPATH=os.path.join(hs.ROOT, "proto", "python"))
    r = subprocess.run([sys.executable, "-c", BLOCKS[index]], cwd=tmp_path, env=env, capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip(), "an example prints what it shows"
