"""Run the repository's scripts as separate processes, without paying their imports each time.

Most of the suite's subprocess runs are refusals that exit within a second of starting, after ~5 s
of importing torch, TorchRL, tensordict, highway-env and Hydra. Here one server process per test
worker imports those once (:data:`PRELOAD`) and then only forks: each run is a fresh process
forked from it, which sets its own argv, working directory, environment, stdin (``/dev/null``) and
stdout/stderr files, runs the script as ``__main__`` and exits with its exit code, as
``python script.py ...`` does. The test worker itself is never forked (its torch thread pools are
running).

What differs from a new interpreter: the preloaded modules are already imported (a script's own
imports find them), and the environment is set after they were imported. Tests that need a fresh
interpreter (signals mid-run, the README's commands) start one with ``subprocess``.
"""

from __future__ import annotations

import atexit
import json
import os
import runpy
import select
import signal
import subprocess
import sys
import tempfile
import threading
import traceback
from pathlib import Path

#: Imported once by the server: what train.py and evaluate.py import (the bulk of their start-up).
PRELOAD = ("safelane.trainer", "safelane.cli", "safelane.evaluation.runner")
HERE = Path(__file__).resolve().parent


def _child(target: list[str], cwd: str, env: dict, stdout: str, stderr: str) -> None:
    """The forked process: ``python <target...>`` (a script and its arguments, or ``-m module``
    and its arguments); never returns."""
    code = 1
    try:
        null = os.open(os.devnull, os.O_RDONLY)
        os.dup2(null, 0)
        os.close(null)
        for fd, path in ((1, stdout), (2, stderr)):
            file = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
            os.dup2(file, fd)
            os.close(file)
        sys.stdin = open(0, closefd=False)  # noqa: SIM115  (the server's buffer is not ours)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        os.chdir(cwd)
        os.environ.clear()
        os.environ.update(env)
        extra = [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p]
        code = 0
        if target[0] == "-m":
            sys.argv = [target[1], *target[2:]]
            sys.path[:0] = [cwd, *extra]
            runpy.run_module(target[1], run_name="__main__", alter_sys=True)
        else:
            sys.argv = list(target)
            sys.path[:0] = [str(Path(target[0]).resolve().parent), *extra]
            runpy.run_path(target[0], run_name="__main__")
    except SystemExit as exit_:
        if exit_.code is None or isinstance(exit_.code, int):
            code = exit_.code or 0
        else:
            print(exit_.code, file=sys.stderr)
            code = 1
    except BaseException:  # what the interpreter prints for an uncaught exception
        traceback.print_exc()
        code = 1
    try:  # an interpreter's exit, in its order (os._exit alone skips both): first the threads'
        # join and their exit hooks (concurrent.futures' and loky's executors shut down there),
        # then the atexit handlers
        threading._shutdown()
        atexit._run_exitfuncs()
        sys.stdout.flush()
        sys.stderr.flush()
    finally:
        os._exit(code)


def serve() -> None:
    """The server: import :data:`PRELOAD`, then for each request line on stdin fork a child,
    answer its pid, wait for it and answer its exit code (negative: killed by that signal)."""
    for module in PRELOAD:
        __import__(module)
    from safelane.sim import kernels

    kernels.load()  # the simulation's numba kernels, compiled once for every forked run
    requests, answers = sys.stdin.buffer, sys.stdout.buffer
    for line in requests:
        request = json.loads(line)
        pid = os.fork()
        if pid == 0:
            _child(**request)
        answers.write(json.dumps({"pid": pid}).encode() + b"\n")
        answers.flush()
        _, status = os.waitpid(pid, 0)
        answers.write(json.dumps({"code": os.waitstatus_to_exitcode(status)}).encode() + b"\n")
        answers.flush()


_server: subprocess.Popen | None = None


def _start_server() -> subprocess.Popen:
    global _server
    if _server is None or _server.poll() is not None:
        path = os.pathsep.join([str(HERE), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep)
        _server = subprocess.Popen(
            [sys.executable, "-c", "import script_server; script_server.serve()"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            bufsize=0,  # unbuffered: select() sees every answer line
            env=dict(os.environ, PYTHONPATH=path, SDL_VIDEODRIVER="dummy"),
        )
        atexit.register(_server.kill)
    return _server


def _answer(server: subprocess.Popen, timeout: float | None) -> dict | None:
    ready, _, _ = select.select([server.stdout], [], [], timeout)
    if not ready:
        return None
    line = server.stdout.readline()
    if not line:
        raise RuntimeError("the script server exited (see the test's stderr)")
    return json.loads(line)


def run(target: list[str], cwd: Path, env: dict, timeout: float) -> subprocess.CompletedProcess:
    """``subprocess.run([sys.executable, *target], capture_output=True, text=True, ...)``, on a
    process forked from the preloaded server."""
    server = _start_server()
    args = [sys.executable, *target]
    with tempfile.TemporaryDirectory() as tmp:
        out, err = Path(tmp, "stdout"), Path(tmp, "stderr")
        request = dict(target=target, cwd=str(cwd), env=env, stdout=str(out), stderr=str(err))
        server.stdin.write(json.dumps(request).encode() + b"\n")
        server.stdin.flush()
        pid = _answer(server, 600)["pid"]  # the first request waits for the server's imports
        answer = _answer(server, timeout)
        if answer is None:
            os.kill(pid, signal.SIGKILL)
            _answer(server, None)
            raise subprocess.TimeoutExpired(args, timeout)
        read = lambda path: path.read_text() if path.exists() else ""  # noqa: E731
        return subprocess.CompletedProcess(args, answer["code"], read(out), read(err))
