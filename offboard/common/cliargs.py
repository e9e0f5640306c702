"""The command lines' one error path: bad input is one line and exit 2, checked up front.

Both ``offboard`` and ``sitl-sim`` check every input that can be checked before anything
starts (files, ports, numbers) and report the first fault as one line that names the
input: ``PROG: error: --log: logs/x: is a directory``. No traceback, nothing armed,
bound or left running. The exit codes are the same for both programs:

* 2, :data:`EXIT_BAD_INPUT`: an argument or a file is wrong; nothing was started;
* 1, :data:`EXIT_FAILURE`: the run failed (a port in use, a flight that failed).
"""

from __future__ import annotations

import argparse
import errno
import math
import os
import socket
import sys
import tempfile
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import NoReturn

__all__ = [
    "EXIT_BAD_INPUT",
    "EXIT_FAILURE",
    "CliError",
    "OneLineParser",
    "check_output_file",
    "check_port",
    "check_port_range",
    "check_ports_free",
    "check_tcp_port_free",
    "ensure_fd_budget",
    "fail",
    "finite",
    "make_parent",
    "natural",
    "MAX_VEHICLES",
]

EXIT_BAD_INPUT = 2
EXIT_FAILURE = 1
MAX_VEHICLES = 255  # MAVLink system ids 1..255 on one network; 0 is broadcast


class CliError(Exception):
    """A fault to report as one line, with the exit code it stands for."""

    def __init__(self, what: str, problem: str, code: int = EXIT_BAD_INPUT) -> None:
        self.what, self.problem, self.code = what, problem, code
        super().__init__(f"{what}: {problem}" if what else problem)


class OneLineParser(argparse.ArgumentParser):
    """argparse with its errors on one line (``PROG: error: ...``) and exit code 2."""

    def error(self, message: str) -> NoReturn:
        prog = self.prog.split()[0]
        self.exit(EXIT_BAD_INPUT, f"{prog}: error: {message} (see {self.prog} --help)\n")


def finite(lo: float | None = None, hi: float | None = None,
           lo_open: bool = False) -> Callable[[str], float]:
    """An argparse ``type`` for a finite number in [lo, hi] (or (lo, hi] with lo_open)."""

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
        if lo is not None and (v <= lo if lo_open else v < lo):
            raise argparse.ArgumentTypeError(f"must be {'>' if lo_open else '>='} {lo:g}, "
                                             f"got {text}")
        if hi is not None and v > hi:
            raise argparse.ArgumentTypeError(f"must be <= {hi:g}, got {text}")
        return v

    parse.__name__ = "number"
    return parse


def natural(text: str) -> int:
    """An argparse ``type`` for an integer >= 0 (a seed)."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
    return v


def _probe(path: Path, what: str) -> tuple[bool, bool]:
    """(is a directory, exists), or a CliError if it cannot be looked at."""
    try:
        return path.is_dir(), path.exists()
    except OSError as exc:
        raise CliError(what, f"{path}: cannot be looked at: {exc.strerror or exc}") from exc


def check_output_file(path: Path, what: str) -> None:
    """``path`` can be created or overwritten as a file: it is not a directory, and its
    nearest existing ancestor is a directory this process can create a file in (tried,
    with a temporary file, since permission bits do not tell for root or a read-only
    mount). Creates no directory: a failed run leaves nothing behind."""
    is_dir, exists = _probe(path, what)
    if is_dir:
        raise CliError(what, f"{path}: is a directory, not a file")
    if exists:
        try:
            with open(path, "ab"):
                pass
        except OSError as exc:
            raise CliError(what, f"{path}: not writable: {exc.strerror or exc}") from exc
        return
    parent = path.absolute().parent
    while not _probe(parent, what)[1]:
        parent = parent.parent
    if not parent.is_dir():
        raise CliError(what, f"{path}: cannot be created: {parent} is not a directory")
    try:
        fd, probe = tempfile.mkstemp(dir=parent, prefix=".write-check-")
    except OSError as exc:
        raise CliError(what, f"{path}: cannot be created in {parent}: "
                             f"{exc.strerror or exc}") from exc
    os.close(fd)
    os.unlink(probe)


def make_parent(path: Path, what: str) -> None:
    """Create ``path``'s directory (after :func:`check_output_file`)."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CliError(what, f"{path}: cannot create its directory: "
                             f"{exc.strerror or exc}") from exc


def check_port(port: int, what: str, allow_zero: bool = False) -> None:
    lo = 0 if allow_zero else 1
    if not lo <= port <= 65535:
        raise CliError(what, f"must be a UDP port in {lo}..65535, got {port}")


def check_port_range(first: int, n: int, what: str) -> None:
    """``n`` consecutive ports from ``first`` all exist."""
    check_port(first, what)
    if first + n - 1 > 65535:
        raise CliError(what, f"{first}..{first + n - 1} for {n} vehicles runs past 65535")


def check_ports_free(ports: Iterable[tuple[str, int, str]]) -> None:
    """Every ``(host, port, whose)`` can be bound (UDP) now; the first that cannot is a
    runtime failure (exit 1) naming the port and whose it is."""
    for host, port, whose in ports:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind((host, port))
        except OSError as exc:
            reason = ("in use by another process" if exc.errno == errno.EADDRINUSE
                      else exc.strerror or str(exc))
            raise CliError(f"UDP {host or '*'}:{port} ({whose})", reason, EXIT_FAILURE) from exc
        finally:
            sock.close()


def check_tcp_port_free(port: int, what: str, host: str = "127.0.0.1") -> None:
    """A TCP server can listen on ``host:port`` now (exit 1 naming it otherwise)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    try:
        sock.bind((host, port))
    except OSError as exc:
        raise CliError(f"TCP {host}:{port} ({what})", exc.strerror or str(exc),
                       EXIT_FAILURE) from None
    finally:
        sock.close()


def ensure_fd_budget(sockets: int, what: str) -> None:
    """This process may open ``sockets`` more file descriptors (and some to spare): raise
    the soft limit towards the hard one if needed, else a clear error."""
    try:
        import resource
    except ImportError:  # not POSIX
        return
    need = sockets + 64  # files, pipes, the interpreter's own
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft == resource.RLIM_INFINITY or soft >= need:
        return
    if hard == resource.RLIM_INFINITY or hard >= need:
        resource.setrlimit(resource.RLIMIT_NOFILE, (need, hard))
        return
    raise CliError(what, f"needs {need} open files, and this process may have at most {hard} "
                         "(ulimit -n)", EXIT_FAILURE)


def fail(prog: str, exc: BaseException, code: int) -> int:
    """Print ``PROG: error: MESSAGE`` on stderr; return ``code``."""
    print(f"{prog}: error: {exc}", file=sys.stderr, flush=True)
    return code
