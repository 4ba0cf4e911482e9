#!/usr/bin/env python3
"""Fault tests across containers: the roles of deploy/docker-compose.yml as separate hosts on a private
network, from the image deploy/build-image.sh builds (no registry needed).

    python3 deploy/test/faults.py test            # every scenario; exit status 1 if one fails
    python3 deploy/test/faults.py test tls        # some of them (names below)
    python3 deploy/test/faults.py bench --runs 3  # docs/BENCHMARKS.md "Containers": compose vs launch vs train

Scenarios: `converge` (the run converges; an actor's process is killed mid-run and restarted),
`learner` (the learner's process is killed mid-run and resumes from its volume at the checkpoint's step
and version), `faults` (one run through: an actor cut off the network for 20 s, a shard cut off for 20 s,
a shard stopped and restarted from its checkpoint, a rolling restart of every actor), `tls` (every
connection over TLS with certificates made for the test).

Without a Docker engine it prints "skipped: no Docker engine" and exits 0. Every container, network and
volume a scenario makes is removed when it ends, also when it fails or is interrupted. Uses only the
standard library, the `docker` CLI, Compose (`docker compose` or `docker-compose`), and openssl (tls).
"""

from __future__ import annotations

import argparse
import io
import json
import os
import re
import secrets
import signal
import socket
import statistics
import subprocess
import sys
import tarfile
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
DEPLOY = ROOT / "deploy"
BASE = DEPLOY / "docker-compose.yml"
CONVERGE = DEPLOY / "test" / "converge.yml"
NO_STOP = DEPLOY / "test" / "no-stop.yml"
TLS = DEPLOY / "test" / "tls.yml"
ACTORS = 2


class Failed(Exception):
    """A check of a scenario did not hold."""


def log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def sh(args: list[str], *, env: dict | None = None, check: bool = True, timeout: float = 300) -> subprocess.CompletedProcess:
    p = subprocess.run(args, env=env, capture_output=True, timeout=timeout)
    if check and p.returncode != 0:
        raise Failed(f"{' '.join(args)} exited {p.returncode}: {p.stderr.decode(errors='replace').strip()[-2000:]}")
    return p


def docker_works() -> bool:
    try:
        return subprocess.run(["docker", "info"], capture_output=True, timeout=30).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


def compose_command() -> list[str]:
    for cmd in (["docker", "compose"], ["docker-compose"]):
        try:
            if subprocess.run(cmd + ["version"], capture_output=True, timeout=30).returncode == 0:
                return cmd
        except OSError:
            continue
    raise Failed("neither `docker compose` nor `docker-compose` works")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def find_genepi() -> Path:
    exe = ROOT / "target" / "release" / "genepi"
    if not exe.exists():
        raise Failed(f"{exe} is missing: cargo build --release first")
    return exe


class Project:
    """One Compose project: its own network, volumes and containers, removed by `down`."""

    def __init__(self, name: str, files: list[Path], tls: Path | None = None):
        self.name = name
        self.files = files
        self.port = free_port()
        self.tls = tls
        self.env = dict(os.environ)
        self.env.update(
            GENEPI_TOKEN=secrets.token_hex(16),
            GENEPI_LEARNER_PORT=str(self.port),
            GENEPI_IMAGE=os.environ.get("GENEPI_IMAGE", "genepi:local"),
        )
        if tls:
            self.env["GENEPI_CERTS"] = str(tls)
        self.compose = compose_command()
        self.genepi = find_genepi()

    def run(self, *args: str, check: bool = True, timeout: float = 300) -> subprocess.CompletedProcess:
        cmd = self.compose + ["-p", self.name] + [x for f in self.files for x in ("-f", str(f))] + list(args)
        return sh(cmd, env=self.env, check=check, timeout=timeout)

    def up(self, actors: int = ACTORS) -> None:
        self.run("up", "-d", "--scale", f"actor={actors}", timeout=600)

    def down(self) -> None:
        self.run("down", "-v", "--remove-orphans", "-t", "5", check=False, timeout=300)
        # Whatever `down` left (a container started by hand, an interrupted `up`), by label.
        label = f"label=com.docker.compose.project={self.name}"
        for kind, ls in (("container", ["ps", "-aq"]), ("network", ["network", "ls", "-q"]), ("volume", ["volume", "ls", "-q"])):
            ids = sh(["docker"] + ls + ["--filter", label], check=False).stdout.decode().split()
            if ids:
                rm = ["docker", kind, "rm", "-f"] if kind != "network" else ["docker", "network", "rm"]
                sh(rm + ids, check=False)

    # --- what is running --------------------------------------------------------------------------
    def containers(self, service: str) -> list[str]:
        out = sh(
            ["docker", "ps", "-a", "--filter", f"label=com.docker.compose.project={self.name}",
             "--filter", f"label=com.docker.compose.service={service}", "--format", "{{.Names}}"]
        ).stdout.decode().split()
        return sorted(out)

    def one(self, service: str) -> str:
        c = self.containers(service)
        if len(c) != 1:
            raise Failed(f"expected one {service} container, found {c}")
        return c[0]

    def network(self) -> str:
        nets = sh(["docker", "network", "ls", "--filter", f"label=com.docker.compose.project={self.name}",
                   "--format", "{{.Name}}"]).stdout.decode().split()
        if len(nets) != 1:
            raise Failed(f"expected one network of {self.name}, found {nets}")
        return nets[0]

    def inspect(self, container: str) -> dict:
        return json.loads(sh(["docker", "inspect", container]).stdout)[0]

    def restarts(self) -> dict[str, int]:
        """Restart count of every container of the project (by name)."""
        ids = sh(["docker", "ps", "-aq", "--filter", f"label=com.docker.compose.project={self.name}"]).stdout.decode().split()
        return {c["Name"].lstrip("/"): c["RestartCount"] for c in map(self.inspect, ids)}

    def running(self, container: str) -> bool:
        return self.inspect(container)["State"]["Running"]

    def ip(self, container: str) -> str | None:
        nets = self.inspect(container)["NetworkSettings"]["Networks"]
        return next((n["IPAddress"] for n in nets.values() if n.get("IPAddress")), None)

    # --- what the roles report --------------------------------------------------------------------
    def status(self) -> dict | None:
        """The learner's Learner.Status (through its published port), None while it does not answer."""
        if self.tls:
            args = [f"https://localhost:{self.port}", "--tls-ca", str(self.tls / "ca.pem")]
        else:
            args = [f"http://127.0.0.1:{self.port}"]
        p = subprocess.run([str(self.genepi), "status", *args, "--timeout-s", "3"], capture_output=True, timeout=30)
        return json.loads(p.stdout) if p.returncode == 0 else None

    def must_status(self) -> dict:
        """Learner.Status, waiting up to 20 s for an answer."""
        return wait("Learner.Status", self.status, 20)

    def inserted(self, container: str) -> int:
        """Items ever inserted into a shard (Replay.Info), waiting up to 20 s for an answer."""
        return wait(f"Replay.Info of {container}", lambda: self.replay_info(container), 20)["tables"][0]["inserted"]

    def replay_info(self, container: str) -> dict | None:
        """A shard's Replay.Info, asked inside its container."""
        url = "https://localhost:50051" if self.tls else "http://localhost:50051"
        extra = ["--tls-ca", "/certs/ca.pem"] if self.tls else []
        p = sh(["docker", "exec", container, "/usr/local/bin/genepi", "status", url, *extra], check=False, timeout=30)
        return json.loads(p.stdout) if p.returncode == 0 else None

    def metrics(self, container: str) -> dict[str, float]:
        """A container's Prometheus counters (name → value summed over labels); empty when unreachable."""
        ip = self.ip(container)
        if not ip:
            return {}
        try:
            text = urllib.request.urlopen(f"http://{ip}:9464/metrics", timeout=3).read().decode()
        except OSError:
            return {}
        out: dict[str, float] = {}
        for line in text.splitlines():
            m = re.match(r"^([a-zA-Z_:][a-zA-Z0-9_:]*)(\{[^}]*\})?\s+(\S+)$", line)
            if m:
                out[m.group(1)] = out.get(m.group(1), 0.0) + float(m.group(3))
        return out

    def logs(self, container: str) -> list[dict]:
        """Its JSON log lines, oldest first (every life of the container)."""
        p = sh(["docker", "logs", container], check=False)
        lines = []
        for raw in (p.stdout + p.stderr).decode(errors="replace").splitlines():
            if raw.startswith("{"):
                try:
                    lines.append(json.loads(raw))
                except json.JSONDecodeError:
                    pass
        lines.sort(key=lambda d: d.get("timestamp", ""))
        return lines

    def summary(self) -> dict | None:
        """The learner's run-folder summary.json, from its volume (None until written)."""
        p = sh(["docker", "cp", f"{self.one('learner')}:/data/run/summary.json", "-"], check=False)
        if p.returncode != 0:
            return None
        with tarfile.open(fileobj=io.BytesIO(p.stdout)) as t:
            member = t.getmembers()[0]
            return json.loads(t.extractfile(member).read())

    def crash(self, container: str) -> None:
        """Kills the container's process with SIGKILL as a crash or the kernel's OOM killer would: from
        outside Docker, so that its restart policy applies (`docker kill` is an explicit stop to Docker,
        which then does not restart the container)."""
        pid = self.inspect(container)["State"]["Pid"]
        try:
            os.kill(pid, signal.SIGKILL)
        except (PermissionError, ProcessLookupError) as e:
            raise Failed(f"cannot kill process {pid} of {container} from this host ({e}); run as root on the engine's host")


def wait(what: str, pred, timeout: float, every: float = 0.5):
    """Polls `pred` until it returns something true; returns it, or fails naming `what`."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        v = pred()
        if v:
            return v
        time.sleep(every)
    raise Failed(f"timed out after {timeout:.0f} s waiting for {what}")


class StepRate:
    """Polls the learner's step every 0.5 s in the background; rates and recovery times from that."""

    def __init__(self, project: Project):
        self.project = project
        self.samples: list[tuple[float, int]] = []
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.loop, daemon=True)
        self.thread.start()

    def loop(self) -> None:
        while not self.stop.is_set():
            s = self.project.status()
            if s:
                self.samples.append((time.monotonic(), s["learner_step"]))
            self.stop.wait(0.5)

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=10)

    def rate(self, t0: float, t1: float) -> float:
        pts = [(t, s) for t, s in self.samples if t0 <= t <= t1]
        if len(pts) < 2 or pts[-1][0] - pts[0][0] < 1.0:
            return 0.0
        return (pts[-1][1] - pts[0][1]) / (pts[-1][0] - pts[0][0])

    def before(self, t: float, window: float = 5.0) -> float:
        return self.rate(t - window, t)

    def recovery(self, healed: float, before: float, timeout: float = 90.0, window: float = 2.0) -> float | None:
        """Seconds from `healed` to the start of the first `window`-second stretch whose step rate is
        back to ≥ 80 % of `before` (0 when the first stretch after it already is)."""
        end = healed + timeout
        while time.monotonic() < end:
            for t, _ in [x for x in self.samples if x[0] >= healed - 0.5]:
                if t + window <= self.samples[-1][0] and self.rate(t, t + window) >= 0.8 * before:
                    return max(0.0, t - healed)
            time.sleep(0.5)
        return None


def converged_summary(p: Project, timeout: float = 480) -> dict:
    s = wait("the learner's summary.json", p.summary, timeout, every=2)
    if not (s.get("converged") and s.get("stopped_by") == "converged"):
        raise Failed(f"the run did not converge: {s}")
    return s


def learner_step_at_least(p: Project, step: int):
    return lambda: (s := p.status()) and s["learner_step"] >= step and s


def actor_counters(p: Project, c: str, timeout: float = 15.0) -> dict[str, float]:
    """An actor's counters; a scrape that fails is retried (a zero read as a count would skew every
    difference taken from it)."""
    m = wait(f"the metrics of {c}", lambda: p.metrics(c), timeout)
    return {k: m.get(f"genepi_actor_{k}_total", 0.0) for k in ("decisions", "transitions_sent", "transitions_dropped")}


# --- scenarios -----------------------------------------------------------------------------------
def scenario_converge(p: Project, figures: dict) -> None:
    t_up = time.monotonic()
    p.up()
    rate = StepRate(p)
    try:
        wait("the learner at step 400", learner_step_at_least(p, 400), 180)
        actor = p.containers("actor")[0]
        before = rate.before(time.monotonic())
        sent_before = actor_counters(p, actor)["transitions_sent"]
        p.crash(actor)
        killed = time.monotonic()
        log(f"killed the process of {actor} at {sent_before:.0f} transitions sent")
        wait(f"{actor} restarted", lambda: p.inspect(actor)["RestartCount"] >= 1 and p.running(actor), 60)
        wait(f"{actor} driving again", lambda: p.metrics(actor).get("genepi_actor_decisions_total", 0) > 0, 60)
        rec = rate.recovery(killed, before)
        s = converged_summary(p)
        figures["converge"] = {
            "time_to_convergence_s": s["time_to_convergence_s"],
            "up_to_convergence_s": time.monotonic() - t_up,
            "steps_to_convergence": s["steps_to_convergence"],
        }
        figures["actor crash"] = {"recovery_s": rec, "rate_before": before, "dropped": "its unsent outbox (not counted: the process died)"}
        log(f"converged after {s['time_to_convergence_s']:.1f} s (learner clock), step {s['steps_to_convergence']}; recovery {rec}")
    finally:
        rate.close()


def checkpoint_lines(lines: list[dict]) -> list[tuple[int, int]]:
    return [
        (int(d["fields"]["step"]), int(d["fields"]["version"]))
        for d in lines
        if d.get("message") in ("learner checkpoint written", "final learner checkpoint written")
    ]


def scenario_learner(p: Project, figures: dict) -> None:
    p.up()
    rate = StepRate(p)
    try:
        learner = p.one("learner")
        wait("the learner at step 400 with a checkpoint", lambda: learner_step_at_least(p, 400)() and checkpoint_lines(p.logs(learner)), 180)
        before = rate.before(time.monotonic())
        last = p.must_status()
        p.crash(learner)
        killed = time.monotonic()
        written = checkpoint_lines(p.logs(learner))
        log(f"killed the learner at step {last['learner_step']}, version {last['policy_version']}; last checkpoint {written[-1]}")
        wait("the learner restarted", lambda: p.inspect(learner)["RestartCount"] >= 1 and p.running(learner), 60)
        resumed = wait(
            "the learner's resume log line",
            lambda: [d for d in p.logs(learner) if d.get("message") == "resumed from checkpoint"],
            60,
        )[0]["fields"]
        step, version = int(resumed["step"]), int(resumed["version"])
        # The checkpoint it resumed from is the last one written before the kill (or one written in the
        # instant between the file's rename and its log line, never past the step it was killed at).
        if not ((step, version) == written[-1] or written[-1][0] < step <= last["learner_step"]):
            raise Failed(f"resumed at step {step} version {version}; the last checkpoint was {written[-1]}")
        first = wait("Learner.Status after the restart", p.status, 60)
        if first["learner_step"] < step or first["policy_version"] < version:
            raise Failed(f"Learner.Status after the restart {first['learner_step']}/{first['policy_version']} is behind the checkpoint {step}/{version}")
        log(f"resumed at step {step}, version {version} (Status: step {first['learner_step']}, version {first['policy_version']})")
        rec = rate.recovery(killed, before)
        converged_summary(p)
        figures["learner crash"] = {
            "recovery_s": rec,
            "rate_before": before,
            "steps_lost": last["learner_step"] - step,
            "dropped": "learner steps since its last checkpoint (steps_lost); no transitions",
        }
    finally:
        rate.close()


def all_alive(p: Project, restarts: dict[str, int]) -> None:
    now = p.restarts()
    for name, n in restarts.items():
        if now.get(name, n) != n:
            raise Failed(f"{name} restarted ({restarts[name]} → {now.get(name)}): something crashed")
        if not p.running(name):
            raise Failed(f"{name} is not running")


def partition(p: Project, container: str, seconds: float = 20.0) -> float:
    net = p.network()
    aliases = p.inspect(container)["NetworkSettings"]["Networks"][net].get("Aliases") or []
    sh(["docker", "network", "disconnect", net, container])
    log(f"cut {container} off {net} for {seconds:.0f} s")
    time.sleep(seconds)
    connect = ["docker", "network", "connect"]
    for a in aliases:
        connect += ["--alias", a]
    sh(connect + [net, container])
    return time.monotonic()


def dropped(p: Project) -> float:
    return sum(actor_counters(p, c)["transitions_dropped"] for c in p.containers("actor"))


def scenario_faults(p: Project, figures: dict) -> None:
    p.up()
    rate = StepRate(p)
    try:
        wait("the learner at step 300", learner_step_at_least(p, 300), 180)
        restarts = p.restarts()
        actors = p.containers("actor")
        shard0, shard1 = p.one("replay-0"), p.one("replay-1")

        # An actor cut off for 20 s: it keeps driving, holds (then drops, counted) what it cannot send,
        # reconnects with backoff.
        a = actors[0]
        before, c0 = rate.before(time.monotonic()), actor_counters(p, a)
        healed = partition(p, a)
        wait(f"{a} sending again", lambda: actor_counters(p, a)["transitions_sent"] > c0["transitions_sent"] + 100, 90)
        c1 = actor_counters(p, a)
        all_alive(p, restarts)
        figures["actor partition 20 s"] = {"recovery_s": rate.recovery(healed, before), "rate_before": before,
                                           "decisions_meanwhile": c1["decisions"] - c0["decisions"],
                                           "dropped": c1["transitions_dropped"] - c0["transitions_dropped"]}
        log(f"{a} reconnected; dropped {c1['transitions_dropped'] - c0['transitions_dropped']:.0f} transitions")

        # A shard cut off for 20 s: the learner trains on the other, actors write to the other.
        before, d0 = rate.before(time.monotonic()), dropped(p)
        s_before = p.must_status()["learner_step"]
        other_before = p.inserted(shard1)
        healed = partition(p, shard0)
        if p.must_status()["learner_step"] <= s_before:
            raise Failed("the learner did not train while a shard was cut off")
        if p.inserted(shard1) <= other_before:
            raise Failed("actors did not write to the other shard while one was cut off")
        info0 = p.inserted(shard0)
        wait(f"{shard0} written again", lambda: p.inserted(shard0) > info0, 90)
        wait("the learner seeing both shards", lambda: (s := p.status()) and all(h["reachable"] for h in s["shards"]), 60)
        all_alive(p, restarts)
        figures["shard partition 20 s"] = {"recovery_s": rate.recovery(healed, before), "rate_before": before, "dropped": dropped(p) - d0}
        log(f"{shard0} reconnected and written again")

        # A shard stopped: its final checkpoint; the learner and actors go on with the other; started
        # again, it restores exactly what it checkpointed and serves again.
        before, d0 = rate.before(time.monotonic()), dropped(p)
        sh(["docker", "stop", "-t", "30", shard1])
        stopped = time.monotonic()
        final = [d for d in p.logs(shard1) if d.get("message") == "final checkpoint written"]
        if not final:
            raise Failed(f"{shard1} wrote no final checkpoint when stopped")
        items = int(final[-1]["fields"]["items"])
        s_before, other_before = p.must_status()["learner_step"], p.inserted(shard0)
        time.sleep(10)
        if p.must_status()["learner_step"] <= s_before:
            raise Failed("the learner did not train with one shard stopped")
        if p.inserted(shard0) <= other_before:
            raise Failed("actors did not re-route to the other shard")
        sh(["docker", "start", shard1])
        healed = time.monotonic()
        restored = wait(f"{shard1} restoring its checkpoint",
                        lambda: [d for d in p.logs(shard1) if d.get("message") == "restored from checkpoint"], 60)
        got = int(restored[-1]["fields"]["items"])
        if got != items:
            raise Failed(f"{shard1} checkpointed {items} items but restored {got}")
        wait(f"{shard1} serving again", lambda: (i := p.replay_info(shard1)) and i["tables"][0]["inserted"] > 0, 60)
        wait("the learner seeing both shards", lambda: (s := p.status()) and all(h["reachable"] for h in s["shards"]), 60)
        figures["shard stop and restart"] = {"recovery_s": rate.recovery(healed, before), "rate_before": before,
                                             "down_s": healed - stopped, "items_restored": got, "dropped": dropped(p) - d0}
        log(f"{shard1} restored {got} items and serves again")

        # A rolling restart of every actor while training.
        before = rate.before(time.monotonic())
        s_before = p.must_status()["learner_step"]
        for a in actors:
            sh(["docker", "restart", "-t", "20", a])
            wait(f"{a} driving again", lambda: p.metrics(a).get("genepi_actor_transitions_sent_total", 0) > 0, 60)
        healed = time.monotonic()
        if p.must_status()["learner_step"] <= s_before:
            raise Failed("the learner did not train through the rolling restart")
        figures["rolling restart of 2 actors"] = {"recovery_s": rate.recovery(healed, before), "rate_before": before,
                                                  "dropped": "the restarted actors' unsent outboxes (counted in their last lives)"}
        restarts = p.restarts()
        all_alive(p, restarts)
        s = p.must_status()
        if not s["converged"]:
            wait("the learner converging", lambda: (x := p.status()) and x["converged"], 240, every=2)
        log("every fault survived; the learner converged")
    finally:
        rate.close()


def make_certs(d: Path) -> None:
    """A CA and, for each server, a certificate for its host name and localhost (EC P-256)."""
    def ossl(*args: str) -> None:
        sh(["openssl", *args])

    ossl("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes", "-days", "2",
         "-subj", "/CN=genepi test CA", "-keyout", str(d / "ca.key"), "-out", str(d / "ca.pem"))
    for name in ("replay-0", "replay-1", "learner"):
        ossl("req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes", "-subj", f"/CN={name}",
             "-keyout", str(d / f"{name}.key"), "-out", str(d / f"{name}.csr"))
        ext = d / f"{name}.ext"
        ext.write_text(f"subjectAltName=DNS:{name},DNS:localhost\nbasicConstraints=CA:FALSE\n"
                       "keyUsage=digitalSignature\nextendedKeyUsage=serverAuth\n")
        ossl("x509", "-req", "-in", str(d / f"{name}.csr"), "-CA", str(d / "ca.pem"), "-CAkey", str(d / "ca.key"),
             "-CAcreateserial", "-days", "2", "-extfile", str(ext), "-out", str(d / f"{name}.pem"))
    for f in d.iterdir():
        f.chmod(0o644)  # read by the containers' user 10001
    d.chmod(0o755)


def scenario_tls(p: Project, figures: dict) -> None:
    p.up()
    wait("the learner over TLS", p.status, 120)
    plain = subprocess.run([str(p.genepi), "status", f"http://127.0.0.1:{p.port}", "--timeout-s", "3"], capture_output=True)
    if plain.returncode == 0:
        raise Failed("the learner answered a plain-text client although it serves TLS")
    s = converged_summary(p)
    figures["tls"] = {"time_to_convergence_s": s["time_to_convergence_s"]}
    log(f"converged over TLS after {s['time_to_convergence_s']:.1f} s")


SCENARIOS = {
    "converge": ([BASE, CONVERGE], scenario_converge),
    "learner": ([BASE, CONVERGE], scenario_learner),
    "faults": ([BASE, NO_STOP], scenario_faults),
    "tls": ([BASE, CONVERGE, TLS], scenario_tls),
}


def run_scenario(name: str, figures: dict) -> bool:
    files, body = SCENARIOS[name]
    certs = Path(tempfile.mkdtemp(prefix="genepi-certs-")) if name == "tls" else None
    p = None
    try:
        if certs:
            make_certs(certs)
        p = Project(f"genepi-test-{name}-{os.getpid()}", files, tls=certs)
        t0 = time.monotonic()
        log(f"{name}: start")
        body(p, figures)
        log(f"{name}: passed ({time.monotonic() - t0:.0f} s)")
        return True
    except Failed as e:
        log(f"{name}: FAILED: {e}")
        if p:
            for c in sh(["docker", "ps", "-a", "--filter", f"label=com.docker.compose.project={p.name}", "--format", "{{.Names}}"], check=False).stdout.decode().split():
                tail = sh(["docker", "logs", "--tail", "15", c], check=False)
                print(f"--- {c} (last lines)\n{(tail.stdout + tail.stderr).decode(errors='replace')}", flush=True)
        return False
    finally:
        if p:
            p.down()
        if certs:
            for f in certs.iterdir():
                f.unlink()
            certs.rmdir()


def build_image() -> None:
    log("building genepi:local")
    p = sh([str(DEPLOY / "build-image.sh")], timeout=900)
    log(p.stdout.decode().strip())


def cmd_test(args) -> int:
    if not docker_works():
        print("container tests: skipped: no Docker engine")
        return 0
    names = args.scenarios or list(SCENARIOS)
    unknown = [n for n in names if n not in SCENARIOS]
    if unknown:
        print(f"unknown scenario(s) {unknown}; known: {list(SCENARIOS)}", file=sys.stderr)
        return 2
    if not args.no_build:
        build_image()
    figures: dict = {}
    passed = [n for n in names if run_scenario(n, figures)]
    print(json.dumps(figures, indent=2, default=str))
    if args.figures:
        Path(args.figures).write_text(json.dumps(figures, indent=2, default=str) + "\n")
    print(f"container tests: {len(passed)} passed, {len(names) - len(passed)} failed")
    return 0 if len(passed) == len(names) else 1


def timed(cmd: list[str], out: Path) -> dict:
    t0 = time.monotonic()
    sh(cmd, timeout=900)
    s = json.loads((out / "summary.json").read_text())
    return {"time_to_convergence_s": s["time_to_convergence_s"], "wall_s": time.monotonic() - t0, "converged": s["converged"]}


def cmd_bench(args) -> int:
    """Time to convergence, 10 agents: Compose (2 shards, 2 actors), `genepi launch` (the same), `genepi train`."""
    if not docker_works():
        print("container bench: skipped: no Docker engine")
        return 0
    if not args.no_build:
        build_image()
    exe = str(find_genepi())
    rows: dict[str, list[dict]] = {"compose": [], "launch": [], "train": []}
    for k in range(args.runs):
        p = Project(f"genepi-bench-{os.getpid()}-{k}", [BASE, CONVERGE])
        try:
            t0 = time.monotonic()
            p.up()
            s = converged_summary(p)
            rows["compose"].append({"time_to_convergence_s": s["time_to_convergence_s"], "wall_s": time.monotonic() - t0, "converged": True})
        finally:
            p.down()
        with tempfile.TemporaryDirectory() as d:
            out = Path(d) / "launch"
            rows["launch"].append(timed([exe, "launch", "--actors", "2", "--shards", "2", "--agents", "10",
                                         "--stop-on-convergence", "--quiet", "--out", str(out)], out))
            out = Path(d) / "train"
            rows["train"].append(timed([exe, "train", "--agents", "10", "--stop-on-convergence", "--quiet", "--out", str(out)], out))
        log(f"run {k + 1}: " + ", ".join(f"{m} {r[-1]['time_to_convergence_s']:.1f} s" for m, r in rows.items()))
    result = {
        m: {
            "median_time_to_convergence_s": statistics.median(r["time_to_convergence_s"] for r in rs),
            "median_wall_s": statistics.median(r["wall_s"] for r in rs),
            "runs": rs,
        }
        for m, rs in rows.items()
    }
    print(json.dumps(result, indent=2))
    if args.figures:
        Path(args.figures).write_text(json.dumps(result, indent=2) + "\n")
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    t = sub.add_parser("test", help="the fault tests")
    t.add_argument("scenarios", nargs="*", help=f"some of {list(SCENARIOS)} (default: all)")
    t.add_argument("--no-build", action="store_true", help="use the genepi:local image as it is")
    t.add_argument("--figures", help="also write the measured figures to this JSON file")
    b = sub.add_parser("bench", help="time to convergence: compose vs launch vs train")
    b.add_argument("--runs", type=int, default=3)
    b.add_argument("--no-build", action="store_true")
    b.add_argument("--figures", help="also write the figures to this JSON file")
    args = ap.parse_args()
    # Interrupted: the `finally` blocks remove what was made.
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(130))
    return cmd_test(args) if args.cmd == "test" else cmd_bench(args)


if __name__ == "__main__":
    sys.exit(main())
