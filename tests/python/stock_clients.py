"""Stock Python gRPC tools against a running PaPRL server, unchanged: grpcio-reflection's
client lists the services and resolves their descriptors, grpcio-health-checking asks health.

    python3 tests/python/stock_clients.py HOST:PORT SERVICE [SERVICE ...]

Exits non-zero when a service is missing or not SERVING.
"""
import sys

import grpc
from grpc_health.v1 import health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha.proto_reflection_descriptor_database import ProtoReflectionDescriptorDatabase
from google.protobuf.descriptor_pool import DescriptorPool


def main() -> int:
    addr, wanted = sys.argv[1], sys.argv[2:]
    channel = grpc.insecure_channel(addr)
    db = ProtoReflectionDescriptorDatabase(channel)
    services = db.get_services()
    print("reflection lists:", ", ".join(services))
    pool = DescriptorPool(db)
    for name in wanted:
        if name not in services:
            print(f"missing service {name}", file=sys.stderr)
            return 1
        methods = [m.name for m in pool.FindServiceByName(name).methods]
        print(f"{name}: {', '.join(methods)}")
        status = health_pb2_grpc.HealthStub(channel).Check(health_pb2.HealthCheckRequest(service=name), timeout=5).status
        if status != health_pb2.HealthCheckResponse.SERVING:
            print(f"{name} health is {status}", file=sys.stderr)
            return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
