"""Shared fixtures of the genepi Python tests.

- ``genepi_bin``: the ``genepi`` binary: ``$GENEPI_BIN``, else ``<repo>/target/release/genepi``; tests
  that need it are skipped (with the reason) when neither exists.
- ``checkpoint``: a trained policy file: ``$GENEPI_TEST_CHECKPOINT``, else one trained here with
  ``genepi train --agents 3 --seed 1 --stop-on-convergence --quiet`` (about 20 s on 2 cores).
- ``policy_server``: ``genepi serve`` of ``checkpoint`` on a free port; yields its address.
- ``start_server``: a factory that starts any ``genepi`` server command on a free port (the port is
  put where ``{port}`` stands in the arguments), waits until it accepts connections, and stops it at
  the end of the test.
"""

from __future__ import annotations

import os

# The policy tests run 11→256 networks on small batches, where a multi-threaded BLAS spends ~40× longer
# synchronising its threads than multiplying (measured on the project's 2-core machines).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
import socket
import subprocess
import time
from pathlib import Path
from typing import Callable, List

import pytest

REPO = Path(__file__).resolve().parents[2]


def _clean_env() -> dict:
    # A server must see only the flags a test gives it, not a developer's GENEPI_* settings.
    env = {k: v for k, v in os.environ.items() if not k.startswith("GENEPI_")}
    env.setdefault("RUST_LOG", "warn")
    return env


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_listening(proc: subprocess.Popen, port: int, log: Path, timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"the server exited with status {proc.returncode}:\n{log.read_text(errors='replace')}")
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.5):
                return
        except OSError:
            time.sleep(0.05)
    raise RuntimeError(f"the server did not listen on port {port} within {timeout_s} s:\n{log.read_text(errors='replace')}")


@pytest.fixture(scope="session")
def genepi_bin() -> Path:
    given = os.environ.get("GENEPI_BIN")
    path = Path(given) if given else REPO / "target" / "release" / "genepi"
    if not path.is_file() or not os.access(path, os.X_OK):
        where = f"GENEPI_BIN={given}" if given else f"{path} (set GENEPI_BIN or run cargo build --release)"
        pytest.skip(f"no genepi binary at {where}")
    return path


@pytest.fixture(scope="session")
def checkpoint(genepi_bin, tmp_path_factory) -> Path:
    given = os.environ.get("GENEPI_TEST_CHECKPOINT")
    if given:
        path = Path(given)
        if not path.is_file():
            pytest.fail(f"GENEPI_TEST_CHECKPOINT={given} is not a file")
        return path
    out = tmp_path_factory.mktemp("run") / "run"
    cmd = [str(genepi_bin), "train", "--agents", "3", "--seed", "1", "--stop-on-convergence", "--quiet", "--out", str(out)]
    done = subprocess.run(cmd, env=_clean_env(), capture_output=True, text=True, timeout=600)
    if done.returncode != 0:
        pytest.fail(f"{' '.join(cmd)} failed ({done.returncode}):\n{done.stdout}\n{done.stderr}")
    return out / "policy.safetensors"


@pytest.fixture
def start_server(genepi_bin, tmp_path) -> Callable[..., str]:
    started: List[subprocess.Popen] = []

    def start(*args: str) -> str:
        port = free_port()
        argv = [str(genepi_bin), *(a.replace("{port}", str(port)) for a in args)]
        log = tmp_path / f"server-{len(started)}.log"
        with open(log, "wb") as f:
            proc = subprocess.Popen(argv, stdout=f, stderr=subprocess.STDOUT, env=_clean_env(), cwd=tmp_path)
        started.append(proc)
        _wait_listening(proc, port, log)
        return f"127.0.0.1:{port}"

    yield start
    for proc in started:
        proc.kill()
        proc.wait(timeout=10)


@pytest.fixture
def policy_server(start_server, checkpoint) -> str:
    return start_server("serve", "--checkpoint", str(checkpoint), "--listen", "127.0.0.1:{port}")
