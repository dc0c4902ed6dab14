"""Run a command under the system-call filter of a systemd unit, as systemd would load it.

    python tests/seccomp_exec.py systemd/pipebotd.service -- COMMAND [ARG...]

The unit's ``SystemCallFilter=`` lines are read in order: the first allow-list
(``@system-service``) starts the set, a ``~`` line removes its groups from it, and
groups are expanded recursively with ``systemd-analyze syscall-filter`` (the table of
the systemd that would run the unit). ``SystemCallErrorNumber=`` is the action of
everything else. The filter is loaded with libseccomp through ctypes and the command
is exec'd: a filter survives ``execve``, so the command and all its children run under
it, as the service would. Exit status 2 if the filter cannot be built here.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import errno
import os
import subprocess
import sys
from functools import cache
from pathlib import Path

SCMP_ACT_ALLOW = 0x7FFF0000


def scmp_act_errno(code: int) -> int:
    return 0x00050000 | (code & 0xFFFF)


@cache
def expand(group: str) -> frozenset[str]:
    """The system calls of ``@group`` (nested groups expanded), or ``{name}`` for a call."""
    if not group.startswith("@"):
        return frozenset({group})
    out = subprocess.run(
        ["systemd-analyze", "syscall-filter", group],
        capture_output=True,
        text=True,
        check=True,
        timeout=30,
    ).stdout
    names: set[str] = set()
    for line in out.splitlines()[1:]:
        item = line.strip()
        if not item or item.startswith("#"):
            continue
        names |= expand(item)
    return frozenset(names)


def unit_filter(unit: Path) -> tuple[frozenset[str], int]:
    """The allowed calls and the errno of the rest, from the unit's [Service] settings."""
    allowed: set[str] | None = None
    code = errno.EPERM
    for raw in unit.read_text().splitlines():
        key, sep, value = raw.strip().partition("=")
        if not sep:
            continue
        if key == "SystemCallErrorNumber":
            code = getattr(errno, value.strip())
        if key != "SystemCallFilter":
            continue
        value = value.strip()
        deny = value.startswith("~")
        names: set[str] = set()
        for item in value.lstrip("~").split():
            names |= expand(item)
        if deny:
            if allowed is not None:
                allowed -= names
        elif allowed is None:
            allowed = names
        else:
            allowed |= names
    if allowed is None:
        raise SystemExit(f"{unit}: no SystemCallFilter allow-list")
    return frozenset(allowed), code


def load(allowed: frozenset[str], code: int) -> int:
    """Load the filter into this process; the number of calls allowed."""
    name = ctypes.util.find_library("seccomp")
    if name is None:
        raise OSError("libseccomp is not installed")
    lib = ctypes.CDLL(name, use_errno=True)
    lib.seccomp_init.restype = ctypes.c_void_p
    lib.seccomp_init.argtypes = [ctypes.c_uint32]
    lib.seccomp_syscall_resolve_name.argtypes = [ctypes.c_char_p]
    lib.seccomp_rule_add.argtypes = [ctypes.c_void_p, ctypes.c_uint32, ctypes.c_int, ctypes.c_uint]
    lib.seccomp_load.argtypes = [ctypes.c_void_p]
    ctx = lib.seccomp_init(scmp_act_errno(code))
    if not ctx:
        raise OSError("seccomp_init failed")
    n = 0
    for call in sorted(allowed):
        nr = lib.seccomp_syscall_resolve_name(call.encode())
        if nr < 0:  # not a call of this architecture (the table lists every arch's)
            continue
        rc = lib.seccomp_rule_add(ctx, SCMP_ACT_ALLOW, nr, 0)
        if rc not in (0, -errno.EEXIST):
            raise OSError(-rc, f"seccomp_rule_add({call})")
        n += 1
    rc = lib.seccomp_load(ctx)
    if rc != 0:
        raise OSError(-rc, "seccomp_load")
    return n


def main(argv: list[str]) -> int:
    if len(argv) < 3 or argv[1] != "--":
        print(__doc__, file=sys.stderr)
        return 2
    try:
        allowed, code = unit_filter(Path(argv[0]))
        n = load(allowed, code)
    except (OSError, subprocess.SubprocessError, FileNotFoundError) as exc:
        print(f"seccomp_exec: cannot build the filter: {exc}", file=sys.stderr)
        return 2
    print(
        f"seccomp_exec: {n} system calls allowed, the rest {errno.errorcode[code]}", file=sys.stderr
    )
    os.execvp(argv[2], argv[2:])


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
