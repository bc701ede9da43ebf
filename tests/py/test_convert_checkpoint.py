"""tools/convert_checkpoint.py: both checkpoint forms (and DataParallel prefixes) convert to the same
file; missing, extra and misshapen tensors are refused with the tensor's name. Run in-process (one
torch import); the C loader reading its output is covered by test_serenet_torch.py and test_recon_cli.py."""
import os
import sys
import tempfile

import pytest
import torch

import serenet_torch_ref as ref

sys.path.insert(0, os.path.join(os.environ["SLFM_SOURCE_ROOT"], "tools"))
import convert_checkpoint  # noqa: E402


def convert(src, dst, *extra):
    convert_checkpoint.main([src, dst, "--trained", "no", *extra])


def refused(src, dst, needle, *extra):
    with pytest.raises(SystemExit) as e:
        convert(src, dst, *extra)
    assert needle in str(e.value)


def test_forms_and_errors(capsys):
    torch.manual_seed(5)
    sd = ref.SeReNet(49).state_dict()
    with tempfile.TemporaryDirectory() as d:
        p = lambda n: os.path.join(d, n)
        torch.save(sd, p("plain.pth"))
        torch.save({"model": {"name": "serenet", "sd": sd}}, p("wrapped.pth"))
        torch.save({"module." + k: v for k, v in sd.items()}, p("dp.pth"))
        for n in ("plain", "wrapped", "dp"):
            convert(p(n + ".pth"), p(n + ".safetensors"))
            assert "194689 parameters" in capsys.readouterr().out
        blobs = [open(p(n + ".safetensors"), "rb").read() for n in ("plain", "wrapped", "dp")]
        assert blobs[0] == blobs[1] == blobs[2]
        bad = dict(sd)
        del bad["fusion.16.bias"]
        torch.save(bad, p("missing.pth"))
        refused(p("missing.pth"), p("x.safetensors"), "missing tensor 'fusion.16.bias'")
        bad = dict(sd)
        bad["fusion.9.weight"] = torch.zeros(16, 16, 3, 3)
        torch.save(bad, p("shape.pth"))
        refused(p("shape.pth"), p("x.safetensors"), "'fusion.9.weight' has shape [16, 16, 3, 3]")
        bad = dict(sd)
        bad["fusion.20.weight"] = torch.zeros(1)
        torch.save(bad, p("extra.pth"))
        refused(p("extra.pth"), p("x.safetensors"), "unexpected tensor 'fusion.20.weight'")
        refused(p("plain.pth"), p("x.safetensors"), "lists 3 views", "--views", "1,2,3")
        assert not os.path.exists(p("x.safetensors"))
