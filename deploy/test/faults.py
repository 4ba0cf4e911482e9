#!/usr/bin/env python3
"""Fault tests across containers: the roles of deploy/docker-compose.yml as separate hosts on a private
network, from the image deploy/build-image.sh builds (no registry needed).

    python3 deploy/test/faults.py test            # every scenario; exit status 1 if one fails
    python3 deploy/test/faults.py test tls        # some of them (names below)
    python3 deploy/test/faults.py bench --runs 3  # docs/BENCHMARKS.md "Containers": compose vs launch vs train
    python3 deploy/test/faults.py scale           # docs/SCALING.md: 1, 2, 4, 8 actor containers
    python3 deploy/test/faults.py soak --minutes 30   # the swarm stack under a fault a minute, then its accounting

Scenarios: `converge` (the run converges; an actor's process is killed mid-run and restarted),
`learner` (the learner's process is killed mid-run and resumes from its volume at the checkpoint's step
and version), `faults` (one run through: an actor cut off the network for 20 s, a shard cut off for 20 s,
a shard stopped and restarted from its checkpoint, a rolling restart of every actor), `tls` (every
connection over TLS with certificates made for the test), `swarm` (deploy/swarm/stack.yml on this
engine as a one-node swarm: a task's process killed, a rolling update of the actors, the actors scaled
to 0 and back, a shard service restarted, the learner's process killed; the run converges and every
transition sent after the actors were scaled to 0 is one a shard inserted). The swarm scenario makes
this engine a swarm manager when it is none, and leaves the swarm again at the end; on a worker node
it prints "swarm: skipped: ...".

Without a Docker engine it prints "skipped: no Docker engine" and exits 0. Every container, network and
volume a scenario makes is removed when it ends, also when it fails or is interrupted. Uses only the
standard library, the `docker` CLI, Compose (`docker compose` or `docker-compose`), openssl (tls), and
nsenter (swarm: a task's metrics are read inside its network namespace).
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
SOAK = DEPLOY / "test" / "soak.yml"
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


class Roles:
    """What the fault tests ask of a deployment, whichever tool runs it: its containers, what the roles
    report, and faults. `up`, `down`, `containers`, `learner_container` and `metrics` are the tool's
    own."""

    name: str
    port: int
    tls: Path | None = None
    genepi: Path

    def up(self, actors: int = ACTORS) -> None:
        raise NotImplementedError

    def down(self) -> None:
        raise NotImplementedError

    def containers(self, service: str) -> list[str]:
        raise NotImplementedError

    def learner_container(self) -> str:
        raise NotImplementedError

    def metrics(self, container: str) -> dict[str, float]:
        raise NotImplementedError

    def one(self, service: str) -> str:
        c = self.containers(service)
        if len(c) != 1:
            raise Failed(f"expected one {service} container, found {c}")
        return c[0]

    def inspect(self, container: str) -> dict:
        return json.loads(sh(["docker", "inspect", container]).stdout)[0]

    def running(self, container: str) -> bool:
        return self.inspect(container)["State"]["Running"]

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

    def logs(self, container: str) -> list[dict]:
        """Its JSON log lines, oldest first (every life of the container)."""
        p = sh(["docker", "logs", container], check=False)
        return json_lines((p.stdout + p.stderr).decode(errors="replace"))

    def run_file(self, name: str) -> dict | None:
        """A JSON file of the learner's run folder, from its volume (None until written)."""
        p = sh(["docker", "cp", f"{self.learner_container()}:/data/run/{name}", "-"], check=False)
        if p.returncode != 0:
            return None
        with tarfile.open(fileobj=io.BytesIO(p.stdout)) as t:
            member = t.getmembers()[0]
            return json.loads(t.extractfile(member).read())

    def summary(self) -> dict | None:
        """The learner's run-folder summary.json (None until written)."""
        return self.run_file("summary.json")

    def audit(self, figures: dict, key: str) -> dict:
        """The run's accounting.json once it is newer than now (the learner rewrites it every second):
        its reconciliation goes into `figures[key]`; unexplained transitions fail the scenario."""
        t0 = wait("accounting.json", lambda: self.run_file("accounting.json"), 30)["wall_time_s"]
        ledger = wait("a newer accounting.json", lambda: (l := self.run_file("accounting.json")) and l["wall_time_s"] >= t0 + 2 and l, 30)
        r = ledger["reconciliation"]
        figures[key] = {k: v for k, v in r.items() if k != "problems"}
        log(f"accounting: {r['writers']} writers, {r['generated']} generated, {r['held']} held, "
            f"{r['dropped_outbox'] + r['dropped_refused'] + r['dropped_shutdown']} dropped, {r['unexplained']} unexplained")
        if r["unexplained"]:
            raise Failed(f"{r['unexplained']} transitions are unexplained: {r['problems']}")
        return ledger

    def crash(self, container: str) -> None:
        """Kills the container's process with SIGKILL as a crash or the kernel's OOM killer would: from
        outside Docker, so that its restart policy applies (`docker kill` is an explicit stop to Docker,
        which then does not restart the container)."""
        pid = self.inspect(container)["State"]["Pid"]
        try:
            os.kill(pid, signal.SIGKILL)
        except (PermissionError, ProcessLookupError) as e:
            raise Failed(f"cannot kill process {pid} of {container} from this host ({e}); run as root on the engine's host")


def json_lines(text: str) -> list[dict]:
    """The JSON log lines of a text, oldest first."""
    lines = []
    for raw in text.splitlines():
        if raw.startswith("{"):
            try:
                lines.append(json.loads(raw))
            except json.JSONDecodeError:
                pass
    lines.sort(key=lambda d: d.get("timestamp", ""))
    return lines


def parse_metrics(text: str) -> dict[str, float]:
    """Prometheus text: name → value summed over labels."""
    out: dict[str, float] = {}
    for line in text.splitlines():
        m = re.match(r"^([a-zA-Z_:][a-zA-Z0-9_:]*)(\{[^}]*\})?\s+(\S+)$", line)
        if m:
            out[m.group(1)] = out.get(m.group(1), 0.0) + float(m.group(3))
    return out


class Project(Roles):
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

    def learner_container(self) -> str:
        return self.one("learner")

    def network(self) -> str:
        nets = sh(["docker", "network", "ls", "--filter", f"label=com.docker.compose.project={self.name}",
                   "--format", "{{.Name}}"]).stdout.decode().split()
        if len(nets) != 1:
            raise Failed(f"expected one network of {self.name}, found {nets}")
        return nets[0]

    def restarts(self) -> dict[str, int]:
        """Restart count of every container of the project (by name)."""
        ids = sh(["docker", "ps", "-aq", "--filter", f"label=com.docker.compose.project={self.name}"]).stdout.decode().split()
        return {c["Name"].lstrip("/"): c["RestartCount"] for c in map(self.inspect, ids)}

    def ip(self, container: str) -> str | None:
        nets = self.inspect(container)["NetworkSettings"]["Networks"]
        return next((n["IPAddress"] for n in nets.values() if n.get("IPAddress")), None)

    def metrics(self, container: str) -> dict[str, float]:
        """A container's Prometheus counters (name → value summed over labels); empty when unreachable."""
        ip = self.ip(container)
        if not ip:
            return {}
        try:
            text = urllib.request.urlopen(f"http://{ip}:9464/metrics", timeout=3).read().decode()
        except OSError:
            return {}
        return parse_metrics(text)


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
    # The learner also writes summary.json when a milestone is reached, still running (`stopped_by`
    # empty): judge the run only once it has said why it stopped.
    s = wait("the learner's final summary.json", lambda: (s := p.summary()) and s.get("stopped_by") and s, timeout, every=2)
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


class Stack(Roles):
    """One Docker Swarm stack deployed by deploy/swarm/up.sh (overlays from `files`), removed by down.sh.
    Every container's log is followed from the moment it is seen, so that the lines of a task that
    Swarm removes (scaled down, rolled, rescheduled) are kept."""

    def __init__(self, name: str, files: list[Path]):
        self.name = name
        self.files = files
        self.port = free_port()
        self.genepi = find_genepi()
        self.followed: dict[str, list[str]] = {}
        self.lock = threading.Lock()
        self.stop = threading.Event()
        self.follower = threading.Thread(target=self.follow_tasks, daemon=True)

    def up(self, actors: int = ACTORS) -> None:
        files = [x for f in self.files for x in ("--file", str(f))]
        p = sh([str(DEPLOY / "swarm" / "up.sh"), "--name", self.name, "--actors", str(actors),
                "--learner-port", str(self.port), *files], timeout=600)
        log(p.stdout.decode().strip().splitlines()[-2])
        self.follower.start()

    def down(self) -> None:
        self.stop.set()
        p = sh([str(DEPLOY / "swarm" / "down.sh"), "--name", self.name], check=False, timeout=300)
        if p.returncode != 0:
            log(f"down.sh: {p.stderr.decode(errors='replace').strip()}")

    def service(self, service: str) -> str:
        return f"{self.name}_{service}"

    def tasks(self, service: str, every: bool = False) -> list[str]:
        """The containers of a service's tasks on this node, oldest first (running only, or every one
        Swarm still keeps)."""
        args = ["docker", "ps", "--filter", f"label=com.docker.swarm.service.name={self.service(service)}",
                "--format", "{{.CreatedAt}}\t{{.Names}}"] + (["-a"] if every else [])
        rows = sorted(line.split("\t") for line in sh(args).stdout.decode().splitlines() if line)
        return [name for _, name in rows]

    def containers(self, service: str) -> list[str]:
        return self.tasks(service)

    def learner_container(self) -> str:
        every = self.tasks("learner", every=True)
        if not every:
            raise Failed("no learner container")
        return every[-1]

    def metrics(self, container: str) -> dict[str, float]:
        """A task's Prometheus counters, read inside its network namespace (an overlay network's
        addresses are not reachable from the host); empty when unreachable."""
        try:
            pid = self.inspect(container)["State"]["Pid"]
        except Failed:
            return {}
        if not pid:
            return {}
        get = "import urllib.request,sys;sys.stdout.write(urllib.request.urlopen('http://127.0.0.1:9464/metrics',timeout=3).read().decode())"
        p = sh(["nsenter", "--target", str(pid), "--net", "--", sys.executable, "-c", get], check=False, timeout=30)
        return parse_metrics(p.stdout.decode()) if p.returncode == 0 else {}

    def follow_tasks(self) -> None:
        # One `docker ps` a second for the whole stack: the poll must not take the CPU the roles need.
        while not self.stop.is_set():
            ps = sh(["docker", "ps", "-a", "--filter", f"label=com.docker.stack.namespace={self.name}",
                     "--format", "{{.Names}}"], check=False).stdout.decode().split()
            for c in ps:
                with self.lock:
                    if c in self.followed:
                        continue
                    self.followed[c] = []
                threading.Thread(target=self.follow, args=(c,), daemon=True).start()
            self.stop.wait(1.0)

    def follow(self, container: str) -> None:
        """`docker logs -f` until the container has ended. A container seen before it started gives an
        empty log that ends at once: then again, each pass reading the whole log from its start."""
        while True:
            p = subprocess.Popen(["docker", "logs", "-f", container], stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
            lines: list[str] = []
            for raw in p.stdout:
                with self.lock:
                    lines.append(raw.decode(errors="replace"))
                    if len(lines) >= len(self.followed[container]):
                        self.followed[container] = lines
            p.wait()
            state = sh(["docker", "inspect", "--format", "{{.State.Status}}", container], check=False)
            if state.returncode != 0 or state.stdout.decode().strip() in ("exited", "dead") or self.stop.is_set():
                return
            time.sleep(0.5)

    def lives(self, service: str) -> dict[str, list[dict]]:
        """Every container of a service seen, with its JSON log lines so far."""
        prefix = self.service(service) + "."
        with self.lock:
            return {c: json_lines("".join(lines)) for c, lines in self.followed.items() if c.startswith(prefix)}

    def logs(self, container: str) -> list[dict]:
        with self.lock:
            if container in self.followed:
                return json_lines("".join(self.followed[container]))
        return super().logs(container)

    def replicas(self, service: str) -> str:
        return sh(["docker", "service", "ls", "--filter", f"name={self.service(service)}",
                   "--format", "{{.Replicas}}"]).stdout.decode().strip()

    def update(self, service: str, *args: str) -> None:
        """`docker service update` (waits until the update converged)."""
        sh(["docker", "service", "update", "--detach=false", "--quiet", *args, self.service(service)], timeout=600)

    def scale(self, service: str, n: int) -> None:
        sh(["docker", "service", "scale", "--detach=false", f"{self.service(service)}={n}"], timeout=600)


class SwarmNode:
    """This engine as a swarm manager for the test: a swarm made here is left again at the end (and the
    `docker_gwbridge` network it made removed); one that was there is used and left as it was. `skip`
    says why Swarm cannot be used (a worker node, or an engine that refuses `docker swarm init`)."""

    def __enter__(self) -> "SwarmNode":
        self.created = False
        self.skip = None
        state = sh(["docker", "info", "--format", "{{.Swarm.LocalNodeState}} {{.Swarm.ControlAvailable}}"]).stdout.decode().split()
        self.had_gwbridge = bool(sh(["docker", "network", "ls", "-q", "--filter", "name=^docker_gwbridge$"]).stdout.strip())
        if state[:1] == ["inactive"]:
            p = sh(["docker", "swarm", "init", "--advertise-addr", "127.0.0.1"], check=False, timeout=120)
            if p.returncode != 0:
                self.skip = f"docker swarm init: {p.stderr.decode(errors='replace').strip()}"
            else:
                self.created = True
                log("made this engine a one-node swarm (left again at the end)")
        elif state != ["active", "true"]:
            self.skip = f"this engine is a swarm node but not a manager ({' '.join(state)})"
        return self

    def __exit__(self, *exc) -> None:
        if self.created:
            sh(["docker", "swarm", "leave", "--force"], check=False, timeout=120)
            if not self.had_gwbridge:
                sh(["docker", "network", "rm", "docker_gwbridge"], check=False)
            log("left the swarm this test made")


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
        s = converged_summary(p)
        figures["learner crash"] = {
            "recovery_s": rec,
            # The learner's clock continues across the resume: the run's time to convergence.
            "time_to_convergence_s": s["time_to_convergence_s"],
            "converged_after_restart_s": time.monotonic() - killed,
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
        p.audit(figures, "faults: accounting.json")
        log("every fault survived; the learner converged; every transition is accounted for")
    finally:
        rate.close()


def driving(p: Roles, n: int):
    """`n` actor containers, every one driving (decisions counted)."""
    def check():
        cs = p.containers("actor")
        return len(cs) == n and all(p.metrics(c).get("genepi_actor_decisions_total", 0) > 0 for c in cs) and cs
    return check


def scenario_swarm(p: Stack, figures: dict) -> None:
    """The stack deployed by up.sh through a task's process killed, a rolling update of the actors,
    the actors scaled to 0 and back, a shard service restarted and the learner's process killed; the
    learner converges, and from the moment the actors were scaled to 0 every transition an actor
    sent is one a shard inserted."""
    t_up = time.monotonic()
    p.up()
    figures["swarm: up.sh"] = {"seconds_until_running": time.monotonic() - t_up}
    rate = StepRate(p)
    try:
        wait("the learner at step 300", learner_step_at_least(p, 300), 240)

        # A task's process killed: Swarm starts a new task in its slot.
        victim = p.containers("actor")[0]
        before = rate.before(time.monotonic())
        p.crash(victim)
        killed = time.monotonic()
        log(f"killed the process of {victim}")
        wait(f"a new task in place of {victim}", lambda: victim not in (cs := p.containers("actor")) and len(cs) == ACTORS, 90)
        wait("every actor driving", driving(p, ACTORS), 90)
        figures["swarm: actor task killed"] = {"recovery_s": rate.recovery(killed, before), "rate_before": before,
                                               "rescheduled_s": time.monotonic() - killed}

        # A rolling update of the actors: one at a time, each stopped before its successor starts.
        old = p.containers("actor")
        before, s_before = rate.before(time.monotonic()), p.must_status()["learner_step"]
        t0 = time.monotonic()
        p.update("actor", "--force")
        rolled = time.monotonic()
        new = p.containers("actor")
        if set(old) & set(new) or len(new) != ACTORS:
            raise Failed(f"the rolling update left {new} (before: {old})")
        lives = p.lives("actor")
        for c in old:
            if not any(d.get("message") == "actor stopped" for d in lives.get(c, [])):
                raise Failed(f"{c} did not stop gracefully in the rolling update")
        wait("every actor driving", driving(p, ACTORS), 90)
        if p.must_status()["learner_step"] <= s_before:
            raise Failed("the learner did not train through the rolling update")
        figures["swarm: rolling update of 2 actors"] = {"seconds": rolled - t0, "recovery_s": rate.recovery(rolled, before),
                                                        "rate_before": before}

        # The actors scaled to 0 (a point where no transition is in flight) and back.
        shards = ("replay-0", "replay-1")
        p.scale("actor", 0)
        wait("no actor running", lambda: not p.containers("actor"), 60)
        seen = set(p.lives("actor"))
        q1 = {s: p.inserted(p.one(s)) for s in shards}
        s_before = p.must_status()["learner_step"]
        p.scale("actor", ACTORS)
        back = time.monotonic()
        wait("every actor driving", driving(p, ACTORS), 90)
        wait("the learner training again", learner_step_at_least(p, s_before + 50), 90)
        figures["swarm: actors scaled to 0 and back"] = {"driving_again_s": time.monotonic() - back}

        # A shard service restarted: its final checkpoint, restored by the new task.
        old_shard = p.one("replay-1")
        before = rate.before(time.monotonic())
        t0 = time.monotonic()
        p.update("replay-1", "--force")
        healed = time.monotonic()
        final = wait(f"{old_shard}'s final checkpoint",
                     lambda: [d for d in p.logs(old_shard) if d.get("message") == "final checkpoint written"], 30)
        items = int(final[-1]["fields"]["items"])
        new_shard = wait("the new replay-1 task", lambda: (c := p.containers("replay-1")) and c[0] != old_shard and c[0], 60)
        restored = wait(f"{new_shard} restoring its checkpoint",
                        lambda: [d for d in p.logs(new_shard) if d.get("message") == "restored from checkpoint"], 60)
        got = int(restored[-1]["fields"]["items"])
        if got != items:
            raise Failed(f"replay-1 checkpointed {items} items but its new task restored {got}")
        wait("the learner seeing both shards", lambda: (s := p.status()) and all(h["reachable"] for h in s["shards"]), 60)
        figures["swarm: shard service restarted"] = {"seconds": healed - t0, "items_restored": got,
                                                     "recovery_s": rate.recovery(healed, before), "rate_before": before}

        # The learner's process killed: restart_policy on-failure starts a new task, which resumes.
        learner = p.one("learner")
        wait("a learner checkpoint", lambda: checkpoint_lines(p.logs(learner)), 60)
        before, last = rate.before(time.monotonic()), p.must_status()
        p.crash(learner)
        killed = time.monotonic()
        new_learner = wait("a new learner task", lambda: (c := p.containers("learner")) and c[0] != learner and c[0], 90)
        resumed = wait("the new learner's resume log line",
                       lambda: [d for d in p.logs(new_learner) if d.get("message") == "resumed from checkpoint"], 60)[0]["fields"]
        written = checkpoint_lines(p.logs(learner))
        step = int(resumed["step"])
        if not (written and written[-1][0] <= step <= last["learner_step"]):
            raise Failed(f"resumed at step {step}; the last checkpoint was {written[-1:]}, the kill at {last['learner_step']}")
        figures["swarm: learner task killed"] = {"recovery_s": rate.recovery(killed, before), "rate_before": before,
                                                 "steps_lost": last["learner_step"] - step}
        log(f"the learner resumed at step {step} (killed at {last['learner_step']})")

        if not p.must_status()["converged"]:
            wait("the learner converging", lambda: (x := p.status()) and x["converged"], 300, every=2)

        # Every transition sent since the actors were scaled to 0 is one a shard inserted.
        p.scale("actor", 0)
        wait("no actor running", lambda: not p.containers("actor"), 60)
        q2 = {s: p.inserted(p.one(s)) for s in shards}
        lives = {c: lines for c, lines in p.lives("actor").items() if c not in seen}
        sent = dropped = 0
        for c, lines in lives.items():
            end = [d["fields"] for d in lines if d.get("message") == "actor stopped"]
            if not end:
                raise Failed(f"{c} has no 'actor stopped' line: it did not stop gracefully")
            sent += int(end[-1]["sent"])
            dropped += int(end[-1]["dropped"])
        inserted = sum(q2[s] - q1[s] for s in shards)
        figures["swarm: accounting"] = {"actor_lives": len(lives), "sent": sent, "inserted": inserted, "dropped": dropped,
                                        "unexplained": inserted - sent}
        log(f"{len(lives)} actor lives sent {sent} transitions, the shards inserted {inserted}; {dropped} dropped")
        if inserted != sent:
            raise Failed(f"the shards inserted {inserted} transitions but the actors sent {sent}")
        # And the run's own accounting, every actor life since the start included.
        ledger = p.audit(figures, "swarm: accounting.json")
        finals = [a for a in ledger["writers"] if a["final"]]
        if len(finals) < len(lives):
            raise Failed(f"{len(finals)} final accounts in accounting.json, {len(lives)} actor lives stopped since the scale to 0")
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
    # Over deploy/swarm/stack.yml (up.sh's --file).
    "swarm": ([NO_STOP], scenario_swarm),
}


def run_scenario(name: str, figures: dict) -> bool:
    if name == "swarm":
        with SwarmNode() as node:
            if node.skip:
                log(f"swarm: skipped: {node.skip}")
                return True
            return run_deployment(name, figures)
    return run_deployment(name, figures)


def run_deployment(name: str, figures: dict) -> bool:
    files, body = SCENARIOS[name]
    certs = Path(tempfile.mkdtemp(prefix="genepi-certs-")) if name == "tls" else None
    p = None
    try:
        if certs:
            make_certs(certs)
        project = f"genepi-test-{name}-{os.getpid()}"
        p = Stack(project, files) if name == "swarm" else Project(project, files, tls=certs)
        t0 = time.monotonic()
        log(f"{name}: start")
        body(p, figures)
        log(f"{name}: passed ({time.monotonic() - t0:.0f} s)")
        return True
    except Failed as e:
        log(f"{name}: FAILED: {e}")
        if p:
            label = f"com.docker.stack.namespace={p.name}" if isinstance(p, Stack) else f"com.docker.compose.project={p.name}"
            for c in sh(["docker", "ps", "-a", "--filter", f"label={label}", "--format", "{{.Names}}"], check=False).stdout.decode().split():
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
    """Time to convergence, 10 agents: Compose (2 shards, 2 actors), Swarm (the same stack, where the
    engine can be a swarm manager), `genepi launch` (the same), `genepi train`."""
    if not docker_works():
        print("container bench: skipped: no Docker engine")
        return 0
    if not args.no_build:
        build_image()
    exe = str(find_genepi())
    rows: dict[str, list[dict]] = {"compose": [], "swarm": [], "launch": [], "train": []}
    with SwarmNode() as node:
        return bench_rounds(args, exe, rows, node)


def converge_once(p: Roles) -> dict:
    """Deploys `p`, waits for the learner's convergence, removes it: the bench's row."""
    try:
        t0 = time.monotonic()
        p.up()
        s = converged_summary(p)
        return {"time_to_convergence_s": s["time_to_convergence_s"], "wall_s": time.monotonic() - t0, "converged": True}
    finally:
        p.down()


def bench_rounds(args, exe: str, rows: dict[str, list[dict]], node: SwarmNode) -> int:
    if node.skip:
        log(f"swarm: skipped: {node.skip}")
        del rows["swarm"]
    for k in range(args.runs):
        rows["compose"].append(converge_once(Project(f"genepi-bench-{os.getpid()}-{k}", [BASE, CONVERGE])))
        if "swarm" in rows:
            rows["swarm"].append(converge_once(Stack(f"genepi-bench-{os.getpid()}-{k}", [CONVERGE])))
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


def net_bytes(pid: int) -> tuple[int, int]:
    """(received, sent) bytes over every interface but loopback of a process's network namespace."""
    rx = tx = 0
    with open(f"/proc/{pid}/net/dev") as f:
        for line in f.readlines()[2:]:
            name, data = line.split(":", 1)
            if name.strip() != "lo":
                cols = data.split()
                rx, tx = rx + int(cols[0]), tx + int(cols[8])
    return rx, tx


def cmd_scale(args) -> int:
    """docs/SCALING.md: learner steps/s and decisions/s with 1, 2, 4, 8 actor containers of a fixed number
    of agents each (the no-stop overlay, 2 shards), each measured over a window after a warm-up."""
    if not docker_works():
        print("container scale: skipped: no Docker engine")
        return 0
    if not args.no_build:
        build_image()
    rows = []
    for n in [int(x) for x in args.actors.split(",")]:
        p = Project(f"genepi-scale-{os.getpid()}-{n}", [BASE, NO_STOP])
        p.env["GENEPI_ACTOR_AGENTS"] = str(args.agents_per_actor)
        try:
            p.up(actors=n)
            wait("the learner at step 200", learner_step_at_least(p, 200), 240)
            time.sleep(args.warmup_s)
            roles = {"learner": [p.one("learner")], "replay": [p.one("replay-0"), p.one("replay-1")],
                     "actor": p.containers("actor")}
            pids = {r: [p.inspect(c)["State"]["Pid"] for c in cs] for r, cs in roles.items()}
            net0 = {r: [net_bytes(x) for x in ps] for r, ps in pids.items()}
            a, t0 = p.must_status(), time.monotonic()
            time.sleep(args.seconds)
            b, t1 = p.must_status(), time.monotonic()
            net1 = {r: [net_bytes(x) for x in ps] for r, ps in pids.items()}
            dt = t1 - t0
            rate = lambda r, i: sum(y[i] - x[i] for x, y in zip(net0[r], net1[r])) / dt
            cpu = sh(["docker", "stats", "--no-stream", "--format", "{{.Name}} {{.CPUPerc}}"]).stdout.decode().split("\n")
            row = {
                "actors": n,
                "agents": n * args.agents_per_actor,
                "learner_steps_per_s": (b["learner_step"] - a["learner_step"]) / dt,
                "decisions_per_s": (b["decisions"] - a["decisions"]) / dt,
                "policy_versions_per_s": (b["policy_version"] - a["policy_version"]) / dt,
                "inserted_per_s": (sum(s["inserted"] for s in b["shards"]) - sum(s["inserted"] for s in a["shards"])) / dt,
                "learner_sent_bytes_per_s": rate("learner", 1),
                "learner_received_bytes_per_s": rate("learner", 0),
                "actors_sent_bytes_per_s": rate("actor", 1),
                "actors_received_bytes_per_s": rate("actor", 0),
                "shards_received_bytes_per_s": rate("replay", 0),
                "shards_sent_bytes_per_s": rate("replay", 1),
                "cpu_percent": {line.split()[0]: line.split()[1] for line in cpu if p.name in line},
            }
            rows.append(row)
            log(f"{n} actors: {row['learner_steps_per_s']:.0f} learner steps/s, {row['decisions_per_s']:.0f} decisions/s")
        finally:
            p.down()
    print(json.dumps(rows, indent=2))
    if args.figures:
        Path(args.figures).write_text(json.dumps(rows, indent=2) + "\n")
    return 0


def rss_mib(pid: int) -> float | None:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def cmd_soak(args) -> int:
    """The swarm stack for MINUTES minutes with a fault every FAULT_EVERY seconds, in turn: an actor
    task's process killed, a shard task's process killed (restored from its last periodic checkpoint,
    losing what it took since), the evaluator's process killed, the learner's process killed; in the
    middle stretch (0.4–0.7 of the run) only actors and shards, so that the learner and the evaluator
    each live past 5 minutes. Then the actors are scaled to 0 and the run's accounting read: every
    transition explained. Resident memory of every task, from /proc, every 10 s."""
    if not docker_works():
        print("container soak: skipped: no Docker engine")
        return 0
    if not args.no_build:
        build_image()
    with SwarmNode() as node:
        if node.skip:
            print(f"container soak: skipped: {node.skip}")
            return 0
        p = Stack(f"genepi-soak-{os.getpid()}", [SOAK])
        result: dict = {"minutes": args.minutes, "fault_every_s": args.fault_every, "faults": [], "memory": {}}
        mem: dict[str, list[tuple[float, float]]] = {}
        try:
            p.up()
            start = time.monotonic()
            wait("the learner at step 300", learner_step_at_least(p, 300), 240)
            rotation = ["actor", "replay", "evaluator", "learner"]
            n, next_fault, last_mem = 0, start + args.fault_every, 0.0
            end = start + args.minutes * 60
            while time.monotonic() < end:
                now = time.monotonic()
                if now - last_mem >= 10:
                    last_mem = now
                    for svc in ("actor", "replay-0", "replay-1", "evaluator", "learner"):
                        for c in p.containers(svc):
                            pid = p.inspect(c)["State"]["Pid"]
                            mib = rss_mib(pid) if pid else None
                            if mib:
                                mem.setdefault(c, []).append((now - start, mib))
                # No fault in the last 2 minutes: every role recovers before the final counts.
                if now >= next_fault and now < end - 120:
                    name = rotation[n % 4]
                    if name in ("evaluator", "learner") and 0.4 <= (now - start) / (args.minutes * 60) < 0.7:
                        name = rotation[n % 2]
                    svc = {"actor": "actor", "replay": f"replay-{(n // 4) % 2}"}.get(name, name)
                    n += 1
                    next_fault += args.fault_every
                    cs = p.containers(svc)
                    if cs:
                        victim = cs[(n // 4) % len(cs)]
                        p.crash(victim)
                        result["faults"].append({"t": round(now - start, 1), "service": svc, "container": victim})
                        log(f"soak {now - start:6.0f} s: killed {victim}")
                    else:
                        result["faults"].append({"t": round(now - start, 1), "service": svc, "container": None})
                time.sleep(1)
            status = p.must_status()
            p.scale("actor", 0)
            wait("no actor running", lambda: not p.containers("actor"), 60)
            ledger = p.audit(result, "accounting")
            result["final_accounts"] = sum(1 for a in ledger["writers"] if a["final"])
            result["learner"] = {k: status.get(k) for k in ("learner_step", "policy_version", "converged", "elapsed_s")}
            result["learner"]["latest_evaluation"] = status.get("latest_evaluation")
        finally:
            for c, series in mem.items():
                warm = [x for x in series if x[0] - series[0][0] >= 300]
                result["memory"][c] = {
                    "lived_s": round(series[-1][0] - series[0][0]),
                    "first_mib": round(series[0][1], 1),
                    "peak_mib": round(max(m for _, m in series), 1),
                    "last_mib": round(series[-1][1], 1),
                    "growth_after_5_min": None if len(warm) < 2 else round((warm[-1][1] - warm[0][1]) / warm[0][1], 4),
                }
            p.down()
        print(json.dumps(result, indent=2))
        if args.figures:
            Path(args.figures).write_text(json.dumps(result, indent=2) + "\n")
        unexplained = result.get("accounting", {}).get("unexplained")
        return 0 if unexplained == 0 else 1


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
    c = sub.add_parser("scale", help="learner steps/s and decisions/s against the number of actor containers")
    c.add_argument("--actors", default="1,2,4,8", help="actor containers per point (comma-separated)")
    c.add_argument("--agents-per-actor", type=int, default=5)
    c.add_argument("--warmup-s", type=float, default=15.0)
    c.add_argument("--seconds", type=float, default=30.0)
    c.add_argument("--no-build", action="store_true")
    c.add_argument("--figures", help="also write the figures to this JSON file")
    k = sub.add_parser("soak", help="the swarm stack under a fault a minute, then its accounting")
    k.add_argument("--minutes", type=float, default=30)
    k.add_argument("--fault-every", type=float, default=60)
    k.add_argument("--no-build", action="store_true")
    k.add_argument("--figures", help="also write the figures to this JSON file")
    args = ap.parse_args()
    # Interrupted: the `finally` blocks remove what was made.
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(130))
    return {"test": cmd_test, "bench": cmd_bench, "scale": cmd_scale, "soak": cmd_soak}[args.cmd](args)


if __name__ == "__main__":
    sys.exit(main())
