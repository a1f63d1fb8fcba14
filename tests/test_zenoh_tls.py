"""The TLS configuration works as documented: a node and a client talk over TLS on loopback."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from stack.runtime.client import GraphClient
from tests.conftest import free_port

RECIPE = """
openssl req -x509 -newkey rsa:2048 -nodes -keyout ca-key.pem -out ca.pem -days 365 -subj /CN=bushwhack-ca
openssl req -newkey rsa:2048 -nodes -keyout server-key.pem -out server.csr -subj /CN=localhost
printf 'subjectAltName=DNS:localhost,IP:127.0.0.1\\n' > ext.cnf
openssl x509 -req -in server.csr -CA ca.pem -CAkey ca-key.pem -CAcreateserial -out server.pem -days 365 -extfile ext.cnf
"""


def test_talker_and_client_over_tls(tmp_path: Path, robot, monkeypatch):
    subprocess.run(["bash", "-euc", RECIPE], cwd=tmp_path, check=True, capture_output=True)
    template = (Path(__file__).parent.parent / "configs/zenoh/tls.yaml").read_text()
    config = tmp_path / "tls.yaml"
    config.write_text(
        template.replace("tls/localhost:7451", f"tls/localhost:{free_port()}").replace("logs/tls/", f"{tmp_path}/")
    )
    monkeypatch.delenv("BW_ZENOH_HUB")  # the suite's private TCP hub must not override the TLS hub
    env = {k: v for k, v in os.environ.items() if k != "BW_ZENOH_HUB"} | {"BW_ZENOH_CONFIG": str(config)}
    talker = subprocess.Popen(
        [sys.executable, "-m", "stack.runtime.demo_nodes", "talker", "--robot", robot, "--set", "rate_hz=50"],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )
    try:
        with GraphClient(robot, str(config)) as client:
            got = list(client.echo("control/wheel_cmd", count=3, timeout_s=15))
        assert len(got) == 3 and all(msg.left == 1.0 for _, _, msg in got)
        assert all(key == f"bw/{robot}/control/wheel_cmd" for key, _, _ in got)
    finally:
        talker.terminate()
        talker.wait(5)
