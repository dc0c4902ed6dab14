"""``pipebot-hil switches|fault|unplug|world``: inject faults into a running dry-run.

A dry-run prints the path of its HIL's control socket; these verbs talk to it::

    pipebot-hil switches --control PATH                      every device's switches now
    pipebot-hil fault --control PATH herkulex silent=true --for 0.6
    pipebot-hil fault --control PATH total-station delay_s=0.3 drop_reply_prob=0.2
    pipebot-hil fault --control PATH autopilot link_loss=true --for 5
    pipebot-hil unplug --control PATH rolling-base --for 2
    pipebot-hil world --control PATH prism_blocked=true --for 3

Values are JSON (``true``, ``0.5``, ``3``); a bare word is a string. With ``--for S``
the previous values come back after S seconds (the command waits for that);
without it the fault stays until set again. Exit status 0, or 2 with one line saying
what the HIL refused.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
from typing import Any

from pipebotd.hil.launcher import HilControl

VERBS = ("switches", "fault", "unplug", "world")


def parse_assignments(items: list[str]) -> dict[str, Any]:
    """``key=value`` pairs, each value JSON where it parses as JSON, else a string."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise ValueError(f"{item!r} is not KEY=VALUE")
        try:
            out[key] = json.loads(raw)
        except json.JSONDecodeError:
            out[key] = raw
    return out


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="pipebot-hil",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = p.add_subparsers(dest="verb", required=True)
    for verb in VERBS:
        s = sub.add_parser(verb)
        s.add_argument(
            "--control", required=True, help="the HIL's control socket (printed by the dry-run)"
        )
        if verb in ("fault", "unplug"):
            s.add_argument(
                "device", help="herkulex, microservo, rolling-base, total-station, autopilot"
            )
        if verb in ("fault", "world"):
            s.add_argument("set", nargs="+", metavar="KEY=VALUE")
        if verb != "switches":
            s.add_argument("--for", dest="for_s", type=float, default=None, metavar="SECONDS")
    return p


async def _run(args: argparse.Namespace) -> None:
    ctl = HilControl(args.control)
    if args.verb == "switches":
        reply = await ctl.request({"cmd": "switches"})
        for device, switches in reply["switches"].items():
            shown = ", ".join(f"{k}={json.dumps(v)}" for k, v in switches.items())
            print(f"{device}: {shown}")
        return
    if args.verb == "unplug":
        await ctl.request({"cmd": "unplug", "device": args.device})
        print(f"{args.device}: unplugged")
        if args.for_s is not None:
            await asyncio.sleep(args.for_s)
            await ctl.request({"cmd": "replug", "device": args.device})
            print(f"{args.device}: plugged back in after {args.for_s:g} s")
        return
    values = parse_assignments(args.set)
    before = (await ctl.request({"cmd": "switches"}))["switches"]
    if args.verb == "fault":
        if args.device not in before:
            raise KeyError(f"no device {args.device!r}; known: {sorted(before)}")
        previous = {k: before[args.device][k] for k in values if k in before[args.device]}
        request: dict[str, Any] = {"cmd": "fault", "device": args.device}
    else:
        previous = {k: before["world"][k] for k in values if k in before["world"]}
        request = {"cmd": "world"}
    await ctl.request({**request, "set": values})
    target = args.device if args.verb == "fault" else "world"
    print(f"{target}: " + ", ".join(f"{k}={json.dumps(v)}" for k, v in values.items()))
    if args.for_s is not None:
        await asyncio.sleep(args.for_s)
        await ctl.request({**request, "set": previous})
        restored = ", ".join(f"{k}={json.dumps(v)}" for k, v in previous.items())
        print(f"{target}: back to {restored} after {args.for_s:g} s")


def main(argv: list[str]) -> int:
    args = _parser().parse_args(argv)
    try:
        asyncio.run(_run(args))
    except (ValueError, KeyError, RuntimeError, OSError, TimeoutError) as exc:
        print(f"pipebot-hil {args.verb}: {exc}", file=sys.stderr)
        return 2
    return 0
