"""Run an emulator (the puck emulator, or the whole emulated lab) in a child
process of its own, and use it from the parent through a proxy.

Why: the puck emulator has to answer wamd's position request within 60 % of
a control period (1.2 ms at 500 Hz) every tick. In one Python process with
other busy threads (the lab's NatNet and hand servers, a test's UDP client,
an environment computing its step) the emulator's thread waits for the GIL:
CPython hands it over only every ``sys.getswitchinterval()`` (5 ms) when the
holder does not block, so requests waited up to several ms
(``scripts/bench_puck_emulator.py`` measures it). A separate process shares
no GIL with the caller, as the real lab's devices share no computer with the
experiment code. In the child the switch interval is cut to
``switch_interval_s`` so that its own server threads (NatNet at 100 Hz, the
hand's pty) give the CAN thread the interpreter back quickly, and the child
may be pinned to a CPU (``cpus``).

The proxy forwards attribute reads and method calls by dotted path over a
``multiprocessing`` pipe: ``proxy.snapshot()``, ``proxy.hand_model.joint_angles()``,
``proxy.wamd.stderr_lines``. Values cross by pickle (copies: mutating a
returned array changes nothing in the child). An exception in the child is
re-raised in the parent with the child's traceback text attached.

The child is started with the ``forkserver`` method (a fork of a clean server
process with the heavy modules preloaded; never a fork of the caller, whose
threads may hold locks), so a start costs tens of ms, not a fresh interpreter.
"""

from __future__ import annotations

import contextlib
import gc
import multiprocessing as mp
import os
import pickle
import sys
import threading
import traceback
from dataclasses import dataclass
from typing import Any, Callable

from .errors import EmulatorProcessError

_PRELOAD = ["numpy", "mujoco", "can", "wam_bridge.cannelloni", "wam_description", "wam_description.scene",
            "wam_lab.puck_emulator", "wam_lab.lab", "wam_lab.physics", "wam_lab.hand.emulator",
            "wam_lab.natnet_emulator"]
_ctx_lock = threading.Lock()
_ctx = None


def _context():
    global _ctx
    with _ctx_lock:
        if _ctx is None:
            ctx = mp.get_context("forkserver")
            ctx.set_forkserver_preload(_PRELOAD)
            _ctx = ctx
        return _ctx


@contextlib.contextmanager
def _without_main():
    """Hide the caller's ``__main__`` while a child starts. multiprocessing
    re-runs the main script (or module) in every spawned/forkserver child so
    that pickled references into it resolve; our factories live in
    ``wam_bridge``, and re-running the caller's script would fail for any
    script without an ``if __name__ == "__main__"`` guard (or repeat its
    work). With no ``__file__`` and no ``__spec__`` multiprocessing skips it,
    as for an interactive session."""
    main = sys.modules.get("__main__")
    saved = {k: main.__dict__[k] for k in ("__file__", "__spec__") if main is not None and k in main.__dict__}
    try:
        for k in saved:
            if k == "__spec__":
                main.__spec__ = None
            else:
                del main.__dict__[k]
        yield
    finally:
        for k, v in saved.items():
            main.__dict__[k] = v


@dataclass
class ProcessOptions:
    """How the child runs. ``cpus``: CPU ids to pin it to (None: any)."""

    switch_interval_s: float = 0.0005
    cpus: tuple[int, ...] | None = None
    # SCHED_FIFO priority of the whole child (every thread inherits it) where
    # permitted, below wamd's (50): the emulated hardware answers on time even
    # when other work fills both cores, as real pucks are their own
    # processors. None or not permitted: normal scheduling (``realtime`` says which).
    realtime_priority: int | None = 40
    start_timeout_s: float = 60.0
    call_timeout_s: float = 30.0


_VALUE, _CALLABLE, _OBJECT = "value", "callable", "object"   # what an attribute read found


def schedule_as_emulator(options: ProcessOptions) -> bool:
    """Run this process as emulated hardware: a short GIL switch interval,
    SCHED_FIFO at ``options.realtime_priority`` where permitted (call before
    any thread starts, so that all inherit it), the CPUs of ``options.cpus``.
    Returns whether real-time scheduling took."""
    sys.setswitchinterval(options.switch_interval_s)
    realtime = False
    if options.realtime_priority is not None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(options.realtime_priority)))
            realtime = True
        except (OSError, AttributeError):
            pass
    if options.cpus:
        try:
            os.sched_setaffinity(0, set(options.cpus))
        except OSError:
            pass
    return realtime


def freeze_after_start() -> None:
    """Everything built so far (modules, the MuJoCo model, tables) lives as
    long as the process: out of the cyclic collector's sight, whose full
    passes over it took ~25 ms (a burst of missed position requests)."""
    gc.collect()
    gc.freeze()


def _serve(conn, factory: Callable[[], Any], options: ProcessOptions) -> None:
    """The child: build the object, start it, answer requests until told to stop."""
    realtime = schedule_as_emulator(options)
    try:
        obj = factory()
        obj.start()
    except BaseException as e:  # reported to the parent, which raises it
        conn.send(("error", f"{type(e).__name__}: {e}", traceback.format_exc()))
        return
    freeze_after_start()
    conn.send(("ok", {"realtime": realtime, "pid": os.getpid()}, None))
    try:
        while True:
            try:
                req = conn.recv()
            except EOFError:
                break
            op, path, args, kwargs = req
            if op == "stop":
                break
            try:
                target = obj
                for part in path:
                    target = getattr(target, part)
                if op == "call":
                    result = target(*args, **kwargs)
                elif op == "get":
                    if callable(target):
                        result = (_CALLABLE, None)
                    else:
                        try:
                            pickle.dumps(target)
                            result = (_VALUE, target)
                        except Exception:   # a live object (a thread, a socket): a view of it
                            result = (_OBJECT, None)
                else:
                    raise EmulatorProcessError(f"unknown request {op!r}")
                conn.send(("ok", result, None))
            except BaseException as e:
                conn.send(("error", f"{type(e).__name__}: {e}", traceback.format_exc()))
    finally:
        try:
            obj.stop()
        finally:
            try:
                conn.send(("stopped", None, None))
            except (BrokenPipeError, OSError):
                pass


class Remote:
    """A view of an attribute path of the child's object: attribute reads
    fetch values, calls run in the child (module docstring)."""

    def __init__(self, owner: "ProcessProxy", path: tuple[str, ...]):
        object.__setattr__(self, "_owner", owner)
        object.__setattr__(self, "_path", path)

    def __getattr__(self, name: str) -> Any:
        if name.startswith("__"):
            raise AttributeError(name)
        path = self._path + (name,)
        kind, value = self._owner._request("get", path)
        if kind == _CALLABLE:
            return lambda *a, **k: self._owner._request("call", path, a, k)
        if kind == _OBJECT:
            return Remote(self._owner, path)
        return value

    def __call__(self, *args, **kwargs) -> Any:
        return self._owner._request("call", self._path, args, kwargs)

    def __repr__(self) -> str:
        return f"<remote {'.'.join(self._path) or 'object'} in pid {self._owner.pid}>"


class ProcessProxy(Remote):
    """``factory()`` built and ``start()``-ed in a child process; this is its
    proxy (a context manager). ``factory`` must be picklable (a module-level
    function or a ``functools.partial`` of one with picklable arguments)."""

    def __init__(self, factory: Callable[[], Any], options: ProcessOptions | None = None, name: str = "emulator"):
        super().__init__(self, ())
        object.__setattr__(self, "_options", options or ProcessOptions())
        object.__setattr__(self, "_factory", factory)
        object.__setattr__(self, "_name", name)
        object.__setattr__(self, "_proc", None)
        object.__setattr__(self, "_conn", None)
        object.__setattr__(self, "_lock", threading.Lock())
        object.__setattr__(self, "realtime", False)   # True once the child runs SCHED_FIFO

    @property
    def pid(self) -> int | None:
        return self._proc.pid if self._proc is not None else None

    def start(self) -> "ProcessProxy":
        if self._proc is not None:
            return self
        ctx = _context()
        parent, child = ctx.Pipe()
        proc = ctx.Process(target=_serve, args=(child, self._factory, self._options), name=self._name, daemon=True)
        with _ctx_lock, _without_main():
            proc.start()
        child.close()
        object.__setattr__(self, "_proc", proc)
        object.__setattr__(self, "_conn", parent)
        if not parent.poll(self._options.start_timeout_s):
            self.stop()
            raise EmulatorProcessError(f"{self._name}: the child process did not start within "
                                       f"{self._options.start_timeout_s:g} s")
        try:
            status, msg, tb = parent.recv()
        except EOFError:
            self.stop()
            raise EmulatorProcessError(f"{self._name}: the child process died while starting "
                                       f"(exit code {proc.exitcode})") from None
        if status != "ok":
            self.stop()
            raise EmulatorProcessError(f"{self._name}: failed to start in its process: {msg}\n{tb}")
        object.__setattr__(self, "realtime", bool(msg["realtime"]))
        return self

    def _request(self, op: str, path: tuple[str, ...], args: tuple = (), kwargs: dict | None = None) -> Any:
        if self._conn is None:
            raise EmulatorProcessError(f"{self._name}: not running")
        with self._lock:
            try:
                self._conn.send((op, path, tuple(args), dict(kwargs or {})))
                if not self._conn.poll(self._options.call_timeout_s):
                    raise EmulatorProcessError(f"{self._name}: no answer to {'.'.join(path)} within "
                                               f"{self._options.call_timeout_s:g} s")
                status, value, tb = self._conn.recv()
            except (EOFError, BrokenPipeError, ConnectionResetError) as e:
                raise EmulatorProcessError(f"{self._name}: the child process is gone "
                                           f"(exit code {self._proc.exitcode})") from e
        if status == "error":
            raise EmulatorProcessError(f"{self._name}: {'.'.join(path)}: {value}\n--- in the child:\n{tb}")
        return value

    def stop(self) -> None:
        proc, conn = self._proc, self._conn
        if proc is None:
            return
        try:
            if conn is not None:
                with self._lock:
                    try:
                        conn.send(("stop", (), (), {}))
                        if conn.poll(10.0):
                            conn.recv()
                    except (EOFError, BrokenPipeError, OSError):
                        pass
            proc.join(10.0)
            if proc.is_alive():
                proc.terminate()
                proc.join(5.0)
        finally:
            if conn is not None:
                conn.close()
            object.__setattr__(self, "_proc", None)
            object.__setattr__(self, "_conn", None)

    def __copy__(self) -> "ProcessProxy":
        return self   # a handle to one live process: copies share it (gymnasium deep-copies env specs)

    def __deepcopy__(self, memo) -> "ProcessProxy":
        return self

    def __enter__(self) -> "ProcessProxy":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def free_cpus() -> list[int]:
    """The CPUs this process may run on."""
    try:
        return sorted(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return list(range(os.cpu_count() or 1))


__all__ = ["ProcessProxy", "ProcessOptions", "Remote", "EmulatorProcessError", "free_cpus"]
