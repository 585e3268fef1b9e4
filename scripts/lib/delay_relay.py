#!/usr/bin/env python3
"""A TCP relay that delays every byte it forwards: the link model of the network-namespace
harness (this kernel has no netem).

    delay_relay.py LISTEN_HOST:PORT TARGET_HOST:PORT [--delay-ms D] [--jitter-ms J]
                   [--loss P] [--rto-ms R] [--seed S]

Each chunk read from one side is written to the other after D ms plus a uniform draw in
[-J, +J] ms (clamped at 0), never before the chunk read before it (TCP keeps its order, so
jitter shows up as bunching, not reordering). With --loss P, each chunk is with
probability P also held R ms (default 200, Linux's minimum retransmission timeout): over
TCP a lost segment arrives late, when retransmitted, never not at all, and everything
behind it waits. Prints one line "ready" on stdout once it listens. Stdlib only.
"""

import argparse
import asyncio
import random
import sys
import time


def parse(hp):
    host, _, port = hp.rpartition(":")
    return host, int(port)


async def pump(reader, writer, delay, jitter, loss, rto, rng, stats, key):
    queue = asyncio.Queue()
    last_due = 0.0

    async def sender():
        while True:
            item = await queue.get()
            if item is None:
                break
            due, data = item
            wait = due - time.monotonic()
            if wait > 0:
                await asyncio.sleep(wait)
            writer.write(data)
            await writer.drain()
        writer.close()

    task = asyncio.ensure_future(sender())
    try:
        while True:
            data = await reader.read(65536)
            if not data:
                break
            d = max(0.0, delay + rng.uniform(-jitter, jitter))
            if loss > 0 and rng.random() < loss:
                d += rto
                stats["lost"] += 1
            due = max(time.monotonic() + d, last_due)
            last_due = due
            stats[key] += len(data)
            await queue.put((due, data))
    except (ConnectionError, OSError):
        pass
    await queue.put(None)
    try:
        await task
    except (ConnectionError, OSError):
        pass


async def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("listen")
    ap.add_argument("target")
    ap.add_argument("--delay-ms", type=float, default=2.0)
    ap.add_argument("--jitter-ms", type=float, default=1.0)
    ap.add_argument("--loss", type=float, default=0.0)
    ap.add_argument("--rto-ms", type=float, default=200.0)
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args()
    rng = random.Random(a.seed)
    delay, jitter = a.delay_ms / 1000.0, a.jitter_ms / 1000.0
    thost, tport = parse(a.target)
    loss, rto = a.loss, a.rto_ms / 1000.0
    stats = {"up": 0, "down": 0, "lost": 0}

    async def handle(creader, cwriter):
        try:
            treader, twriter = await asyncio.open_connection(thost, tport)
        except OSError as e:
            print(f"relay: cannot reach {a.target}: {e}", file=sys.stderr, flush=True)
            cwriter.close()
            return
        await asyncio.gather(
            pump(creader, twriter, delay, jitter, loss, rto, rng, stats, "up"),
            pump(treader, cwriter, delay, jitter, loss, rto, rng, stats, "down"),
        )

    host, port = parse(a.listen)
    server = await asyncio.start_server(handle, host, port)
    print("ready", flush=True)
    async with server:
        await server.serve_forever()


if __name__ == "__main__":
    try:
        asyncio.run(main())
    except KeyboardInterrupt:
        pass
