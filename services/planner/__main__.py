"""Shell of the planner service. For now it joins the bus, holds its liveliness token and reports
health; its algorithm arrives in its own issue."""

from __future__ import annotations

import asyncio

from shared.service import ServiceContext, run

NAME = "planner"


async def main(ctx: ServiceContext) -> None:
    await asyncio.Event().wait()  # nothing to do yet but stay alive and healthy


if __name__ == "__main__":
    run(NAME, main)
