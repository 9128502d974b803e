"""`viper env serve --backend alfworld` runs this: EnvService over ALFWorld's own engine.

    alfworld_service.py --data DIR [--address HOST:PORT] [--auth-token-file F] [--port-file F]

Runs in the engine's venv (.venv-alfworld, made by scripts/install_deps.sh). Exits 2 with a
message naming the problem for a bad flag, a missing data folder or an unreadable proto.
"""

import argparse
import concurrent.futures
import os
import signal
import sys
import tempfile
import threading

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
DEFAULT_PROTO = os.path.join(HERE, "..", "..", "proto", "env.proto")


def fail(message):
    print(f"alfworld_service: {message}", file=sys.stderr, flush=True)
    sys.exit(2)


def load_stubs(proto_path):
    """Generates env_pb2 / env_pb2_grpc from the project's proto into a scratch folder."""
    from grpc_tools import protoc
    import importlib
    proto_path = os.path.abspath(proto_path)
    if not os.path.isfile(proto_path):
        fail(f"proto file {proto_path} does not exist")
    out = tempfile.mkdtemp(prefix="viper-env-stubs-")
    include = os.path.join(os.path.dirname(protoc.__file__), "_proto")
    rc = protoc.main(["protoc", f"-I{os.path.dirname(proto_path)}", f"-I{include}",
                      f"--python_out={out}", f"--grpc_python_out={out}", proto_path])
    if rc != 0:
        fail(f"protoc failed on {proto_path} (exit {rc})")
    sys.path.insert(0, out)
    name = os.path.splitext(os.path.basename(proto_path))[0]
    return importlib.import_module(f"{name}_pb2"), importlib.import_module(f"{name}_pb2_grpc")


def parse_args(argv):
    p = argparse.ArgumentParser(prog="viper env serve --backend alfworld",
                                description="EnvService over ALFWorld's own text engine")
    p.add_argument("--data", required=True, help="ALFWorld data folder ($ALFWORLD_DATA, holding json_2.1.1/)")
    p.add_argument("--address", default="127.0.0.1:0", help="host:port to listen on (port 0 picks one)")
    p.add_argument("--auth-token-file", default="", help="file whose first line is the bearer token")
    p.add_argument("--port-file", default="", help="write the bound port here once serving")
    p.add_argument("--max-sessions", type=int, default=64)
    p.add_argument("--max-slots", type=int, default=256)
    p.add_argument("--max-batch-items", type=int, default=64)
    p.add_argument("--threads", type=int, default=8, help="gRPC worker threads (engine calls take one lock)")
    p.add_argument("--tls-ca-file", default="", help="PEM CA file: turns TLS on (clients under --tls-mutual)")
    p.add_argument("--tls-cert-file", default="", help="PEM certificate chain this server presents")
    p.add_argument("--tls-key-file", default="", help="PEM private key of --tls-cert-file")
    p.add_argument("--tls-mutual", action="store_true", help="require client certificates signed by --tls-ca-file")
    p.add_argument("--proto", default=DEFAULT_PROTO, help=argparse.SUPPRESS)
    return p.parse_args(argv)


def read_token(path):
    if not path:
        return ""
    try:
        with open(path, "r", encoding="utf-8") as f:
            token = f.readline().strip()
    except OSError as e:
        fail(f"cannot read --auth-token-file {path}: {e.strerror}")
    if not token:
        fail(f"--auth-token-file {path} is empty")
    return token


def read_pem(flag, path):
    try:
        with open(path, "rb") as f:
            data = f.read()
    except OSError as e:
        fail(f"cannot read {flag} {path}: {e.strerror}")
    if b"-----BEGIN " not in data:
        fail(f"{flag} {path} holds no PEM data")
    return data


def server_credentials(args, grpc):
    """None for plaintext; else TLS credentials (the same rules as the C++ services)."""
    if not args.tls_ca_file:
        if args.tls_cert_file or args.tls_key_file or args.tls_mutual:
            fail("--tls-ca-file is empty, so TLS is off, but --tls-cert-file, --tls-key-file or --tls-mutual is set")
        return None
    if not args.tls_cert_file or not args.tls_key_file:
        fail("TLS is on (--tls-ca-file) and this process serves gRPC: it needs --tls-cert-file and --tls-key-file")
    return grpc.ssl_server_credentials(
        [(read_pem("--tls-key-file", args.tls_key_file), read_pem("--tls-cert-file", args.tls_cert_file))],
        root_certificates=read_pem("--tls-ca-file", args.tls_ca_file),
        require_client_auth=args.tls_mutual)


def read_health_request(data):
    """HealthCheckRequest's `service` (field 1, a string) from its wire bytes; other fields skipped."""
    def varint(at):
        value, shift = 0, 0
        while True:
            if at >= len(data):
                raise ValueError("truncated varint")
            byte = data[at]
            value |= (byte & 0x7F) << shift
            at, shift = at + 1, shift + 7
            if not byte & 0x80:
                return value, at
    service, at = "", 0
    while at < len(data):
        key, at = varint(at)
        field, wire = key >> 3, key & 7
        if wire == 0:
            _, at = varint(at)
        elif wire == 2:
            length, at = varint(at)
            if at + length > len(data):
                raise ValueError("truncated field")
            if field == 1:
                service = data[at:at + length].decode("utf-8")
            at += length
        else:
            raise ValueError(f"wire type {wire}")
    return service


def add_health_service(grpc, server, served):
    """grpc.health.v1.Health/Check, as the C++ servers answer it (gRPC's default health service) and
    as Kubernetes' gRPC probes call it: SERVING for "" and each service in `served`, NOT_FOUND for
    other names. Unauthenticated, like theirs. The two messages are one field each, so they are
    read and written here rather than generated: HealthCheckResponse{status: SERVING} is 08 01."""
    serving = bytes([0x08, 0x01])

    def check(service, context):
        if service not in served:
            context.abort(grpc.StatusCode.NOT_FOUND, f"unknown service '{service}'")
        return serving

    def parse(data):
        try:
            return read_health_request(data)
        except (ValueError, UnicodeDecodeError):
            return None  # answered NOT_FOUND: None is no service's name

    handler = grpc.method_handlers_generic_handler("grpc.health.v1.Health", {
        "Check": grpc.unary_unary_rpc_method_handler(check, request_deserializer=parse,
                                                     response_serializer=lambda r: r)})
    server.add_generic_rpc_handlers((handler,))


def main(argv):
    args = parse_args(argv)
    for flag in ("max_sessions", "max_slots", "max_batch_items", "threads"):
        if getattr(args, flag) < 1:
            fail(f"--{flag.replace('_', '-')} must be >= 1")
    import grpc
    from games import GameListError, resolve_data_root, available_splits
    try:
        root = resolve_data_root(args.data)
    except GameListError as e:
        fail(str(e))
    token = read_token(args.auth_token_file)
    credentials = server_credentials(args, grpc)
    pb, pb_grpc = load_stubs(args.proto)
    import service
    options = service.ServiceOptions(max_sessions=args.max_sessions, max_slots_per_session=args.max_slots,
                                     max_batch_items=args.max_batch_items, auth_token=token)
    servicer = service.AlfworldEnvService(pb, root, options)
    # Handlers first: a SIGTERM that arrives once the port file exists must reach stop.set().
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda s, _f: stop.set())
    server = grpc.server(concurrent.futures.ThreadPoolExecutor(max_workers=args.threads))
    pb_grpc.add_EnvServiceServicer_to_server(servicer, server)
    add_health_service(grpc, server, {"", "viper.env.v1.EnvService"})
    try:
        port = (server.add_secure_port(args.address, credentials) if credentials is not None
                else server.add_insecure_port(args.address))
    except RuntimeError as e:
        fail(f"cannot listen on {args.address}: {e}")
    if port == 0:
        fail(f"cannot listen on {args.address}")
    server.start()
    host = args.address.rsplit(":", 1)[0]
    transport = (("mutual TLS" if args.tls_mutual else "TLS") + f" with {args.tls_cert_file}" if credentials is not None
                 else "plaintext: for loopback development")
    print(f"viper env serve: alfworld backend listening on {host}:{port} (data {root}, splits "
          f"{', '.join(available_splits(root)) or 'none'}; auth: {'bearer token' if token else 'none'}; "
          f"{transport})", flush=True)
    if args.port_file:
        tmp = args.port_file + ".tmp"
        with open(tmp, "w") as f:
            f.write(f"{port}\n")
        os.replace(tmp, args.port_file)
    while not stop.wait(timeout=1.0):
        pass
    print("viper env serve: shutting down", flush=True)
    server.stop(grace=5).wait()
    sys.stdout.flush()
    sys.stderr.flush()
    # Interpreter teardown with gRPC's and the engine's threads can stall; nothing is left to save.
    os._exit(0)


if __name__ == "__main__":
    main(sys.argv[1:])
