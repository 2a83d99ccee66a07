"""A second OS process for the integration tests: `python -m tests.integration.peer MODE HUB KEY`.

publish  — puts Text("<i>") on KEY every 50 ms, forever (the test kills it)
serve    — a queryable on KEY answering Text("<pid>: <request text>")
token    — holds the liveliness token KEY
Prints "ready" once declared, then runs until SIGTERM or SIGKILL.
"""

from __future__ import annotations

import asyncio
import os
import signal
import sys

from shared.bus import Bus
from shared.config import ZenohSettings
from shared.messages import Text


async def main(mode: str, hub: str, key: str) -> None:
    stop = asyncio.Event()
    asyncio.get_running_loop().add_signal_handler(signal.SIGTERM, stop.set)
    async with Bus(ZenohSettings(connect=[hub])) as bus:
        if mode == "publish":
            pub = bus.publisher(key, Text)
            print("ready", flush=True)
            i = 0
            while not stop.is_set():
                pub.put(Text(stamp=float(i), text=str(i)))
                i += 1
                try:
                    await asyncio.wait_for(stop.wait(), 0.05)
                except TimeoutError:
                    pass
            return
        if mode == "serve":
            async def answer(request):
                return Text(text=f"{os.getpid()}: {request.message.text if request.message else ''}")

            bus.queryable(key, answer, Text)
        elif mode == "token":
            bus.declare_token(key)
        else:
            raise SystemExit(f"unknown mode {mode}")
        print("ready", flush=True)
        await stop.wait()


if __name__ == "__main__":
    asyncio.run(main(*sys.argv[1:4]))
