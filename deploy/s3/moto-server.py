"""An S3-compatible server for trying the registry on S3: moto's server (PyPI `moto[server]`)
with one bucket made, printing `READY host:port` once it answers.

    python3 deploy/s3/moto-server.py BUCKET [--host 127.0.0.1] [--port 0] [--until-stdin-closes]

Used by the registry's S3 test (an ephemeral loopback port; it ends when the test closes its
stdin), by deploy/test-stack.sh, and by deploy/docker-compose.s3.yml inside a moto image. moto
keeps objects in memory: a restart of this server empties the bucket.
"""

import argparse
import signal
import sys
import threading

import boto3
from moto.server import ThreadedMotoServer


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("bucket")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=0, help="0 picks a free port (printed)")
    p.add_argument("--until-stdin-closes", action="store_true", help="serve until stdin reaches EOF")
    a = p.parse_args()
    server = ThreadedMotoServer(ip_address=a.host, port=a.port, verbose=False)
    server.start()
    host, port = server.get_host_and_port()
    s3 = boto3.client(
        "s3",
        endpoint_url=f"http://{'127.0.0.1' if host == '0.0.0.0' else host}:{port}",
        region_name="us-east-1",
        aws_access_key_id="test",
        aws_secret_access_key="test",
    )
    s3.create_bucket(Bucket=a.bucket)
    print(f"READY {host}:{port}", flush=True)
    if a.until_stdin_closes:
        sys.stdin.read()
    else:
        stop = threading.Event()
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, lambda *_: stop.set())
        stop.wait()
    server.stop()


if __name__ == "__main__":
    main()
