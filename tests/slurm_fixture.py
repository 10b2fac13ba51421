"""A throw-away one-node Slurm cluster for tests (tests/test_slurm.py).

``LocalSlurm(root).start()`` writes a munge key and a ``slurm.conf`` for this
machine under ``root`` (state, spool, logs, pid files, sockets: all there),
starts ``munged``, ``slurmctld`` and ``slurmd`` as foreground processes, each
in its own session, and waits until the node is idle. ``stop()`` kills all
three sessions (and any job processes left under them); it is safe to call
twice and after a failed start. Clients find the cluster through
``LocalSlurm.env`` (``SLURM_CONF``).

``ensure_installed()`` installs the Debian packages (``slurmctld slurmd
slurm-client munge``) with apt-get when they are missing; it returns None
when Slurm is usable, else the reason it is not (for ``pytest.skip``).

Run by hand to get a cluster to play with::

    python tests/slurm_fixture.py /tmp/slurm     # prints the SLURM_CONF to export; Ctrl-C stops
"""
from __future__ import annotations

import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

PACKAGES = ("slurmctld", "slurmd", "slurm-client", "munge")
BINARIES = ("slurmctld", "slurmd", "sbatch", "scontrol", "munged")


def _missing_binaries():
    return [b for b in BINARIES if shutil.which(b) is None and not os.path.exists(f"/usr/sbin/{b}")]


def ensure_installed(timeout=900) -> str | None:
    """Install Slurm and munge from Debian if missing. None when usable, else why not."""
    missing = _missing_binaries()
    if not missing:
        return None
    if os.geteuid() != 0:
        return f"Slurm not installed ({', '.join(missing)} missing) and not root, cannot apt-get install"
    if shutil.which("apt-get") is None:
        return f"Slurm not installed ({', '.join(missing)} missing) and no apt-get to install it"
    env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
    cmd = ["apt-get", "install", "-y", "--no-install-recommends", *PACKAGES]
    out = ""
    for attempt in range(2):
        try:
            r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)
        except subprocess.TimeoutExpired:
            return f"apt-get install {' '.join(PACKAGES)} did not finish in {timeout} s"
        out = r.stdout + r.stderr
        if r.returncode == 0:
            break
        if attempt == 0:   # stale package lists: update once and retry
            subprocess.run(["apt-get", "update"], env=env, capture_output=True, timeout=timeout)
    missing = _missing_binaries()
    if missing:
        tail = " | ".join(out.strip().splitlines()[-3:])
        return f"could not install Slurm with apt-get ({', '.join(missing)} still missing): {tail}"
    return None


def _sbin(name):
    return shutil.which(name) or f"/usr/sbin/{name}"


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _node_line():
    """``NodeName=... CPUs=... Sockets...`` for this machine, from ``slurmd -C`` (else nproc)."""
    host = socket.gethostname().split(".")[0]
    try:
        r = subprocess.run([_sbin("slurmd"), "-C"], capture_output=True, text=True, timeout=30)
        line = next(l for l in r.stdout.splitlines() if l.startswith("NodeName="))
        fields = [f for f in line.split() if not f.startswith(("NodeName=", "RealMemory="))]
        return host, f"NodeName={host} NodeAddr=127.0.0.1 " + " ".join(fields)
    except (OSError, StopIteration, subprocess.SubprocessError):
        return host, f"NodeName={host} NodeAddr=127.0.0.1 CPUs={os.cpu_count() or 1}"


class LocalSlurm:
    def __init__(self, root):
        self.root = Path(root)
        self.procs: dict[str, subprocess.Popen] = {}
        self.host = None
        self.cpus = None

    # ---- configuration ----
    @property
    def conf(self) -> Path:
        return self.root / "etc" / "slurm.conf"

    @property
    def env(self) -> dict:
        """Environment for Slurm clients (sbatch, scontrol, srun) and pardem submit."""
        env = dict(os.environ, SLURM_CONF=str(self.conf))
        for k in [k for k in env if k.startswith(("SLURM_", "SBATCH_", "SRUN_", "SALLOC_")) and k != "SLURM_CONF"]:
            del env[k]      # never inherit an outer job's settings
        return env

    def write_config(self):
        r = self.root
        for d in ("etc", "state", "spool", "log", "run", "munge", "munge/key"):
            (r / d).mkdir(parents=True, exist_ok=True)
        os.chmod(r, 0o755)
        os.chmod(r / "munge", 0o755)           # the socket's directory: reachable by every client
        os.chmod(r / "munge" / "key", 0o700)   # the key: munged only
        key = r / "munge" / "key" / "munge.key"
        if not key.exists():
            key.write_bytes(os.urandom(1024))
            os.chmod(key, 0o400)
        self.host, node = _node_line()
        m = re.search(r"CPUs=(\d+)", node)
        self.cpus = int(m.group(1)) if m else 1
        user = "root" if os.geteuid() == 0 else os.environ.get("USER", "root")
        self.conf.write_text(f"""\
# generated by tests/slurm_fixture.py for a one-node test cluster
ClusterName=pardemtest
SlurmctldHost={self.host}(127.0.0.1)
SlurmUser={user}
SlurmdUser=root
SlurmctldPort={_free_port()}
SlurmdPort={_free_port()}
AuthType=auth/munge
CredType=cred/munge
# cred_expire also sets how long a requeued job waits before it may start again (default 121 s)
AuthInfo=socket={r}/munge/munge.socket,cred_expire=10
StateSaveLocation={r}/state
SlurmdSpoolDir={r}/spool
SlurmctldPidFile={r}/run/slurmctld.pid
SlurmdPidFile={r}/run/slurmd.pid
SlurmctldLogFile={r}/log/slurmctld.log
SlurmdLogFile={r}/log/slurmd.log
SlurmctldDebug=info
SlurmdDebug=info
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
MpiDefault=none
JobRequeue=1
ReturnToService=2
SchedulerType=sched/builtin
SchedulerParameters=sched_interval=2
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
MinJobAge=3600
KillWait=10
InactiveLimit=0
SlurmdTimeout=60
{node} State=UNKNOWN
PartitionName=debug Nodes={self.host} Default=YES MaxTime=INFINITE State=UP
""")

    # ---- daemons ----
    def _spawn(self, name, cmd):
        log = open(self.root / "log" / f"{name}.out", "ab")
        self.procs[name] = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                            env=self.env, start_new_session=True)
        log.close()

    def start(self, timeout=60):
        self.write_config()
        r = self.root
        self._spawn("munged", [_sbin("munged"), "-F", "--force", f"--key-file={r}/munge/key/munge.key",
                               f"--socket={r}/munge/munge.socket", f"--pid-file={r}/munge/munged.pid",
                               f"--log-file={r}/log/munged.log", f"--seed-file={r}/munge/key/munged.seed"])
        self._wait_for(lambda: (r / "munge" / "munge.socket").exists(), 20, "munged socket")
        # -i: ignore saved state; -c: clear saved jobs (fresh cluster every time)
        self._spawn("slurmctld", [_sbin("slurmctld"), "-D", "-c", "-i", "-f", str(self.conf)])
        self._wait_for(lambda: self.scontrol("ping").returncode == 0 and "UP" in self.scontrol("ping").stdout,
                       timeout, "slurmctld")
        self._spawn("slurmd", [_sbin("slurmd"), "-D", "-N", self.host, "-f", str(self.conf)])
        self._wait_for(self._node_idle, timeout, f"node {self.host} idle")
        return self

    def _node_idle(self):
        r = self.scontrol("show", "node", self.host, "-o")
        return r.returncode == 0 and re.search(r"State=IDLE\b", r.stdout) is not None

    def _wait_for(self, cond, timeout, what):
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            for name, p in self.procs.items():
                if p.poll() is not None:
                    raise RuntimeError(f"{name} exited ({p.returncode}) while waiting for {what}:\n{self.logs()}")
            try:
                if cond():
                    return
            except (OSError, subprocess.SubprocessError):
                pass
            time.sleep(0.3)
        raise RuntimeError(f"timed out after {timeout} s waiting for {what}:\n{self.logs()}")

    def logs(self, lines=40) -> str:
        out = []
        for f in sorted((self.root / "log").glob("*")):
            text = f.read_text(errors="replace").splitlines()[-lines:]
            out.append(f"--- {f} ---\n" + "\n".join(text))
        return "\n".join(out)

    def stop(self):
        """Kill the daemons and everything they started (jobs too): stop order slurmd, slurmctld, munged."""
        for name in ("slurmd", "slurmctld", "munged"):
            p = self.procs.pop(name, None)
            if p is None:
                continue
            _kill_session(p)
        # job steps (slurmstepd) run in their own sessions: kill any whose command line names our config
        for pid in _pids_mentioning(str(self.root)):
            try:
                os.kill(pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    # ---- clients ----
    def scontrol(self, *args, timeout=30):
        return subprocess.run(["scontrol", *args], capture_output=True, text=True, env=self.env, timeout=timeout)

    def jobs(self, job_id) -> list[dict]:
        """``scontrol show job -o ID``: one dict per job (array tasks each), {} fields as key=value."""
        r = self.scontrol("show", "job", "-o", str(job_id))
        if r.returncode != 0:
            return []
        return [dict(re.findall(r"(\w+)=(\S*)", line)) for line in r.stdout.splitlines() if line.strip()]

    def wait(self, job_ids, timeout, poll=2.0) -> dict:
        """Wait until every job (array tasks included) has ended; returns {JobId: JobState}."""
        final = {"COMPLETED", "FAILED", "CANCELLED", "TIMEOUT", "NODE_FAIL", "OUT_OF_MEMORY", "BOOT_FAIL",
                 "DEADLINE", "PREEMPTED"}
        t_end = time.monotonic() + timeout
        states = {}
        while True:
            states = {}
            for jid in job_ids:
                rows = self.jobs(jid)
                if not rows:
                    states[str(jid)] = "UNKNOWN"
                for row in rows:
                    states[row.get("JobId", str(jid))] = row.get("JobState", "UNKNOWN")
            if states and all(s in final for s in states.values()):
                return states
            if time.monotonic() > t_end:
                raise TimeoutError(f"jobs not done after {timeout} s: {states}\n{self.logs()}")
            time.sleep(poll)


def _kill_session(p: subprocess.Popen):
    try:
        os.killpg(p.pid, signal.SIGTERM)
    except (ProcessLookupError, PermissionError):
        pass
    try:
        p.wait(timeout=10)
    except subprocess.TimeoutExpired:
        pass
    try:
        os.killpg(p.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass
    try:
        p.wait(timeout=10)
    except subprocess.TimeoutExpired:
        pass


def _pids_mentioning(text: str) -> list[int]:
    """Processes (other than us) whose command line or environment mentions ``text`` (our temp dir)."""
    me, pids = os.getpid(), []
    for d in os.listdir("/proc"):
        if not d.isdigit() or int(d) == me:
            continue
        for what in ("cmdline", "environ"):
            try:
                with open(f"/proc/{d}/{what}", "rb") as fh:
                    if text.encode() in fh.read():
                        pids.append(int(d))
                        break
            except OSError:
                pass
    return pids


if __name__ == "__main__":
    root = Path(sys.argv[1] if len(sys.argv) > 1 else "/tmp/pardem-slurm")
    why = ensure_installed()
    if why:
        sys.exit(why)
    cluster = LocalSlurm(root)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))   # kill PID also stops the daemons
    try:
        cluster.start()
        print(f"export SLURM_CONF={cluster.conf}   # Ctrl-C stops the cluster", flush=True)
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        pass
    finally:
        cluster.stop()
