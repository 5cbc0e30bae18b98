"""Suite-wide test settings: DDS and name lookups stay on the machine, rendering is headless, each run its own domain."""
import os

# Hard rule: nothing leaves 127.0.0.1. Set before any test (or subprocess it starts) touches DDS.
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
# Name lookups stay on the machine too: torch's TCPStore (the DDP rendezvous) names every peer
# ::ffff:127.0.0.1, which /etc/hosts never lists, so glibc would ask the DNS server; attempts:0 makes
# the resolver send nothing (/etc/hosts still answers). tests/train/test_rendezvous_loopback.py checks.
os.environ["RES_OPTIONS"] = " ".join([os.environ.get("RES_OPTIONS", ""), "attempts:0"]).strip()
os.environ.setdefault("MUJOCO_GL", "egl")

