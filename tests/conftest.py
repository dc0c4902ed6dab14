"""Shared fixtures: no task left behind, a port per test, a scratch HIL world."""

from __future__ import annotations

import asyncio
import os
import socket
from collections.abc import AsyncIterator, Iterator
from pathlib import Path

import pytest
from hypothesis import settings

from pipebotd.config import load_scenario
from pipebotd.config.scenario import Scenario

# `make test` (and so CI) runs the property tests on a fixed seed: what passed here passes
# there. `make fuzz` explores on a fresh random seed each run (and ten times the examples
# where a test does not set its own); what it finds becomes an @example.
settings.register_profile("ci", derandomize=True, database=None, print_blob=True)
settings.register_profile("fuzz", max_examples=1000, print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

ROOT = Path(__file__).resolve().parent.parent
PAPER_SCENARIO = ROOT / "config" / "scenarios" / "paper-two-arrays.toml"


@pytest.fixture(autouse=True)
async def no_leftover_tasks() -> AsyncIterator[None]:
    """Fail any async test that leaves a task running when it returns."""
    yield
    current = asyncio.current_task()
    for _ in range(3):  # let cancelled tasks finish their cleanup
        await asyncio.sleep(0)
    leftover = [t for t in asyncio.all_tasks() if t is not current and not t.done()]
    if leftover:
        for t in leftover:
            t.cancel()
        await asyncio.gather(*leftover, return_exceptions=True)
        names = ", ".join(sorted(t.get_name() + ":" + repr(t.get_coro()) for t in leftover))
        pytest.fail(f"test left {len(leftover)} task(s) running: {names}")


def free_udp_port() -> int:
    """A UDP port nobody holds now; unique per test when tests run in parallel."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def udp_port() -> int:
    return free_udp_port()


@pytest.fixture
def paper_scenario() -> Scenario:
    return load_scenario(PAPER_SCENARIO)


@pytest.fixture
def hil_dir(tmp_path: Path) -> Iterator[Path]:
    d = tmp_path / "hil"
    d.mkdir()
    yield d


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Longest first: the tests marked ``long`` (``minutes=`` their real time, 1 if not
    given) go to the workers before the rest, so a whole-mission test does not start last
    and leave the other workers idle (xdist hands tests out in this order; ``make test``
    hands them out one at a time, ``--maxschedchunk 1``)."""

    def minutes(item: pytest.Item) -> float:
        mark = item.get_closest_marker("long")
        return 0.0 if mark is None else float(mark.kwargs.get("minutes", 1.0))

    items.sort(key=lambda item: -minutes(item))
