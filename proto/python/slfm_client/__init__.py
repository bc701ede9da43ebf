"""Python client for slfmd's HTTP API (standard library + numpy + tifffile).

    from slfm_client import Client
    c = Client("http://127.0.0.1:8080", token_file="/var/lib/slfmd/token")
    c.start(mode="serenet")
    for vol in c.new_volumes(count=3, timeout=30):
        print(vol.id, vol.data.shape, vol.voxel_um, vol.metadata.get("optics_preset"))
    c.stop()

Every call raises SlfmError (status, code, message, field) for an error reply.
"""
from .client import Client, Event, SlfmError, Volume

__all__ = ["Client", "Event", "SlfmError", "Volume"]
