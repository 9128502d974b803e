"""A TCP relay that adds latency, for the multi-host test on a kernel without netem: every chunk
read from either side is written to the other side `delay ± jitter` ms later, in order (a chunk
never overtakes the one before it), as a link with that one-way delay would deliver it.

    delay_relay.py --delay-ms 100 --jitter-ms 20 LISTEN_HOST:PORT=TARGET_HOST:PORT ...
"""

import argparse
import asyncio
import random
import sys
import time


async def pump(reader, writer, delay_s, jitter_s, stats):
    queue = asyncio.Queue()

    async def deliver():
        while True:
            due, data = await queue.get()
            if data is None:
                break
            wait = due - time.monotonic()
            if wait > 0:
                await asyncio.sleep(wait)
            writer.write(data)
            await writer.drain()
        writer.close()

    sender = asyncio.ensure_future(deliver())
    last_due = 0.0
    try:
        while True:
            data = await reader.read(65536)
            if not data:
                break
            stats["bytes"] += len(data)
            due = max(last_due, time.monotonic() + delay_s + random.uniform(-jitter_s, jitter_s))
            last_due = due
            await queue.put((due, data))
    except (ConnectionError, OSError):
        pass
    await queue.put((0.0, None))
    try:
        await sender
    except (ConnectionError, OSError):
        pass


async def serve(listen, target, delay_s, jitter_s, stats):
    host, port = listen.rsplit(":", 1)
    thost, tport = target.rsplit(":", 1)

    async def handle(client_reader, client_writer):
        try:
            up_reader, up_writer = await asyncio.open_connection(thost, int(tport))
        except OSError:
            client_writer.close()
            return
        stats["connections"] += 1
        await asyncio.gather(pump(client_reader, up_writer, delay_s, jitter_s, stats),
                             pump(up_reader, client_writer, delay_s, jitter_s, stats))

    server = await asyncio.start_server(handle, host, int(port))
    return server


async def main(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--delay-ms", type=float, required=True)
    p.add_argument("--jitter-ms", type=float, default=0)
    p.add_argument("routes", nargs="+", help="LISTEN_HOST:PORT=TARGET_HOST:PORT")
    args = p.parse_args(argv)
    stats = {"connections": 0, "bytes": 0}
    servers = []
    for route in args.routes:
        listen, _, target = route.partition("=")
        servers.append(await serve(listen, target, args.delay_ms / 1e3, args.jitter_ms / 1e3, stats))
    print(f"delay_relay: {len(servers)} routes, {args.delay_ms:.0f} ± {args.jitter_ms:.0f} ms each way", flush=True)
    while True:
        await asyncio.sleep(10)
        print(f"delay_relay: {stats['connections']} connections, {stats['bytes']} bytes relayed", flush=True)


if __name__ == "__main__":
    try:
        asyncio.run(main(sys.argv[1:]))
    except KeyboardInterrupt:
        pass
