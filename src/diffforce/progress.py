"""Progress that never goes silent: each long phase of a command (compiling a program, a report, a
search) says what it is doing and for how long, on standard error.

`phase(label)` is a context manager. On a terminal a line is rewritten every second with the elapsed
time ("compiling the tuning loss ... 12 s"); elsewhere (a log file, CI) it writes one line when the
phase starts and one when it ends, so a log shows what ran and how long. `fold_xla_alarms()` keeps
XLA's "Very slow compile?" alarms (written by its C++ logger at error level, straight to file
descriptor 2) off the user's terminal: the phase's line says "(a slow compile)" instead.
"""
import contextlib
import os
import sys
import threading
import time

ANNOUNCE_S = 10.0  # work planned beyond this says its estimate before it starts
_state = threading.local()
_alarms = {"count": 0}  # XLA alarms seen since the current phase began
ENABLED = {"on": True}  # library callers (tests, loops of many runs) may switch phases off
_terminal = {"stream": None}  # the real standard error while fd 2 goes through the alarm filter
_SYNC = b"\x00diffforce-progress-sync\x00"  # written to fd 2 at a phase's end: the filter has read all before it
_synced = threading.Event()


def _drain() -> None:
    """Wait until the alarm filter has read everything written to fd 2 so far (a phase's line
    then counts the alarms its own block caused)."""
    if _terminal["stream"] is None:
        return
    _synced.clear()
    try:
        os.write(2, _SYNC + b"\n")
    except OSError:
        return
    _synced.wait(timeout=2.0)


def terminal():
    """Where progress is drawn: standard error as the user sees it (bypassing the alarm filter, which
    passes whole lines only, so that a bar rewritten with \\r shows as it changes)."""
    return _terminal["stream"] or sys.stderr


def _line(label: str, elapsed: float, done: bool, planned: float | None = None) -> str:
    slow = " (a slow compile)" if _alarms["count"] else ""
    if done:
        return f"{label}: done in {elapsed:.0f} s{slow}"
    if planned is None:
        return f"{label} ... {elapsed:.0f} s{slow}"
    left = f"about {planned - elapsed:.0f} s left" if elapsed < planned else "past the plan"
    return f"{label} ... {elapsed:.0f} s of {planned:.0f} s planned, {left}{slow}"


def _planned_text(seconds: float) -> str:
    return f"{seconds:.3g} s" if seconds < 120 else f"{seconds / 60:.3g} min" if seconds < 7200 else f"{seconds / 3600:.3g} h"


@contextlib.contextmanager
def phase(label: str, enabled: bool = True, planned_s: float | None = None):
    """Say what the block is doing, with its elapsed time, until it ends. With `planned_s` (the
    work's estimate, studies/budget.py: compiling not counted) beyond ANNOUNCE_S, the first line
    says the estimate, and the terminal's line the time left by it."""
    if planned_s is not None and planned_s >= ANNOUNCE_S:
        label = f"{label} (planned: about {_planned_text(planned_s)} after compiling)"
    else:
        planned_s = None
    if not (enabled and ENABLED["on"]) or getattr(_state, "active", False):  # phases do not nest on screen
        yield
        return
    _state.active = True
    _alarms["count"] = 0
    stream = terminal()
    tty = stream.isatty()
    t0 = time.perf_counter()
    stop = threading.Event()

    def tick():
        while not stop.wait(1.0):
            stream.write("\r" + _line(label, time.perf_counter() - t0, False, planned_s) + "\033[K")
            stream.flush()
    ticker = threading.Thread(target=tick, daemon=True) if tty else None
    stream.write(_line(label, 0.0, False) + ("" if tty else "\n"))
    stream.flush()
    if ticker:
        ticker.start()
    try:
        yield
    finally:
        stop.set()
        if ticker:
            ticker.join()
        _drain()
        stream.write(("\r" if tty else "") + _line(label, time.perf_counter() - t0, True) + ("\033[K" if tty else "") + "\n")
        stream.flush()
        _state.active = False


def _is_alarm_start(line: bytes) -> bool:
    return b"slow_operation_alarm" in line


@contextlib.contextmanager
def fold_xla_alarms():
    """Route file descriptor 2 through a filter while the block runs: XLA's slow-compile alarm (its
    log line and the starred block after it) is counted for the phase's line, everything else
    reaches the terminal unchanged. A no-op where fd 2 cannot be redirected."""
    try:
        saved = os.dup(2)
        read, write = os.pipe()
    except OSError:
        yield
        return
    sys.stderr.flush()
    os.dup2(write, 2)
    os.close(write)

    def pump():
        stars = 0  # inside an alarm: the lines of stars still to come (its block opens and closes with one)
        with os.fdopen(read, "rb", buffering=0) as pipe:
            pending = b""
            while chunk := pipe.read(65536):
                *lines, pending = (pending + chunk).split(b"\n")
                for line in lines:
                    if line == _SYNC:
                        _synced.set()
                    elif _is_alarm_start(line):
                        _alarms["count"] += 1
                        stars = 2
                    elif stars and (not line.strip() or line.strip().startswith(b"*") or b"slow compile" in line.lower()):
                        stars -= line.strip().startswith(b"*")  # its blank line, stars and message: all the alarm's
                    else:
                        stars = 0
                        os.write(saved, line + b"\n")
            if pending:
                os.write(saved, pending)
    pumper = threading.Thread(target=pump, daemon=True)
    pumper.start()
    _terminal["stream"] = os.fdopen(os.dup(saved), "w", buffering=1)
    try:
        yield
    finally:
        sys.stderr.flush()
        _terminal["stream"].close()
        _terminal["stream"] = None
        os.dup2(saved, 2)  # closes the pipe's last write end: the pump drains it and ends
        pumper.join(timeout=5)
        os.close(saved)
