"""``pardem submit``: fill the Slurm job scripts in ``slurm/`` from a site profile and submit a workflow.

Workflows (each a chain of ``sbatch --parsable`` submissions):

``uniaxial``  ``uniaxial_fill.sbatch`` (``--fill-only``) → ``uniaxial_level.sbatch`` (array over the
              levels, ``--dependency=afterok:<fill>``) → ``uniaxial_collect.sbatch``
              (``--dependency=afterany:<array>``; fails naming missing levels). All three share the
              run directory ``runs/<name>/<fill job id>``.
``scaling``   ``scaling_array.sbatch`` (one task per line of a list of ``--set`` overrides: the
              product of the ``--sweep KEY=V1,V2,...`` options, or a ``--list`` file) →
              ``scaling_collect.sbatch`` (``--dependency=afterany``; summary.json files → CSV).
``run``       ``run.sbatch``: one run of any scene, requeued from its checkpoint until done.

The profile is a TOML file with the keys of :data:`PROFILE_KEYS` (``partition`` required); an
unknown key, a missing partition, a bad value or an unknown workflow is refused with one line
before anything is submitted. ``--dry-run`` prints the generated scripts and the sbatch commands.

``python -m pardem.submit scaling-collect ...`` is the scaling collect step (see
:func:`collect_scaling`).
"""
from __future__ import annotations

import argparse
import csv
import itertools
import json
import os
import re
import shlex
import shutil
import subprocess
import sys
import time
import tomllib
from pathlib import Path

SLURM_DIR = Path(__file__).resolve().parents[1] / "slurm"
WORKFLOWS = ("uniaxial", "scaling", "run")
# key -> (check, description, default)
PROFILE_KEYS = {
    "account": ("str", "a string", None),
    "partition": ("str", "a string", None),
    "qos": ("str", "a string", None),
    "modules": ("strlist", "a list of module names", []),
    "ranks_per_node": ("posint", "a positive integer", 1),
    "nodes": ("posint", "a positive integer", 1),
    "time_limit": ("time", '"HH:MM:SS" (or "D-HH:MM:SS")', "01:00:00"),
    "signal_seconds": ("posint", "a positive integer (seconds)", 300),
    "extra_sbatch": ("strlist", 'a list of sbatch options (["--mem=8G", "--constraint=cpu"])', []),
}
COLLECT_TIME_S = 1800        # the collect jobs ask for at most 30 minutes
DRY_MARK = "### pardem submit --dry-run:"   # starts each printed script (and the scaling list) in a dry run


class SubmitError(ValueError):
    """A refused profile, workflow, configuration or submission (reported as one line)."""


def parse_time(text: str) -> int:
    """``HH:MM:SS`` or ``D-HH:MM:SS`` → seconds (refuses anything else)."""
    m = re.fullmatch(r"(?:(\d+)-)?(\d+):([0-5]\d):([0-5]\d)", text) if isinstance(text, str) else None
    if not m:
        raise SubmitError(f'profile time_limit: "{text}" is not "HH:MM:SS" (or "D-HH:MM:SS")')
    d, h, mi, s = (int(x) if x else 0 for x in m.groups())
    return ((d * 24 + h) * 60 + mi) * 60 + s


def format_time(seconds: int) -> str:
    return f"{seconds // 3600:02d}:{seconds % 3600 // 60:02d}:{seconds % 60:02d}"


def load_profile(path) -> dict:
    """Read and check a site profile; returns it with defaults filled in."""
    raw = {}
    if path is not None:
        try:
            with open(path, "rb") as fh:
                raw = tomllib.load(fh)
        except FileNotFoundError:
            raise SubmitError(f"--profile {path}: no such file") from None
        except tomllib.TOMLDecodeError as exc:
            raise SubmitError(f"--profile {path}: not valid TOML ({exc})") from None
    where = f"profile {path}" if path else "profile (none given: use --profile site.toml)"
    for key in raw:
        if key not in PROFILE_KEYS:
            raise SubmitError(f"{where}: unknown key '{key}' (allowed: {', '.join(PROFILE_KEYS)})")
    if not raw.get("partition"):
        raise SubmitError(f"{where}: 'partition' is required")
    prof = {}
    for key, (kind, desc, default) in PROFILE_KEYS.items():
        v = raw.get(key, default)
        if v is None:
            prof[key] = None
            continue
        ok = {"str": lambda x: isinstance(x, str) and x.strip() != "" and "\n" not in x,
              "strlist": lambda x: isinstance(x, list) and all(isinstance(i, str) and i.strip() and "\n" not in i
                                                               for i in x),
              "posint": lambda x: isinstance(x, int) and not isinstance(x, bool) and x > 0,
              "time": lambda x: isinstance(x, str)}[kind](v)
        if not ok:
            raise SubmitError(f"{where}: {key} = {v!r}: must be {desc}")
        prof[key] = v
    limit = parse_time(prof["time_limit"])
    if prof["signal_seconds"] >= limit:
        raise SubmitError(f"{where}: signal_seconds = {prof['signal_seconds']} must be shorter than "
                          f"time_limit {prof['time_limit']} ({limit} s)")
    prof["extra_sbatch"] = [x.strip()[len("#SBATCH"):].strip() if x.strip().startswith("#SBATCH") else x.strip()
                            for x in prof["extra_sbatch"]]
    for x in prof["extra_sbatch"]:
        if not x.startswith("-"):
            raise SubmitError(f"{where}: extra_sbatch entry '{x}' is not an sbatch option (--name=value)")
    return prof


def _pardem_exe() -> str:
    """The pardem command of this installation (next to this Python, else on PATH)."""
    here = os.path.join(os.path.dirname(sys.executable), "pardem")
    if os.path.exists(here):
        return os.path.abspath(here)
    found = shutil.which("pardem")
    if found:
        return os.path.abspath(found)
    raise SubmitError("cannot find the pardem command (install pardem into the environment you submit from)")


def _bash_words(words) -> str:
    return " ".join(shlex.quote(str(w)) for w in words)


def render(template: str, values: dict) -> str:
    """Fill ``{{KEY}}`` placeholders of a slurm/ template (all of them, or refuse)."""
    text = (SLURM_DIR / template).read_text()
    common = (SLURM_DIR / "common.sh").read_text().rstrip("\n")
    values = dict(values, COMMON=common)

    def sub(m):
        key = m.group(1)
        if key not in values:
            raise SubmitError(f"slurm/{template}: placeholder {{{{{key}}}}} has no value")
        return str(values[key])
    return re.sub(r"\{\{([A-Z_]+)\}\}", sub, text)


def _sbatch_extra(prof) -> str:
    lines = []
    if prof["account"]:
        lines.append(f"#SBATCH --account={prof['account']}")
    if prof["qos"]:
        lines.append(f"#SBATCH --qos={prof['qos']}")
    lines += [f"#SBATCH {x}" for x in prof["extra_sbatch"]]
    return "\n".join(lines) if lines else "# (no account, qos or extra sbatch options in the profile)"


def _check_config(workflow, config, overrides) -> dict:
    """Load and validate the scene (same rules as pardem run), so that a bad file fails here, not in a job."""
    from pardem import config as cfgmod
    if not os.path.isfile(config):
        raise SubmitError(f"{config}: no such configuration file")
    raw = cfgmod.load_raw(config, overrides)
    if "uniaxial" in raw:
        from pardem.protocols.uniaxial import expand
        _, uni = expand(raw)
        return {"uniaxial": uni}
    if workflow == "uniaxial":
        raise SubmitError(f"{config}: not a uniaxial preset (no [uniaxial] table); use the run workflow")
    if "silo" in raw:
        from pardem.protocols.silo import expand as expand_silo
        _, silo = expand_silo(raw)
        return {"silo": silo}
    cfgmod.validate(raw)
    return {}


def sweep_lines(sweeps, list_file) -> list[str]:
    """The scaling tasks: one line of overrides each, from ``--list`` or the product of ``--sweep``."""
    lines = []
    if list_file:
        try:
            text = Path(list_file).read_text()
        except OSError as exc:
            raise SubmitError(f"--list {list_file}: {exc.strerror}") from None
        lines = [ln.strip() for ln in text.splitlines() if ln.strip() and not ln.strip().startswith("#")]
    axes = []
    for s in sweeps:
        if "=" not in s:
            raise SubmitError(f"--sweep {s}: expected KEY=V1,V2,...")
        key, vals = s.split("=", 1)
        vals = [v for v in vals.split(",") if v != ""]
        if not key or not vals or any(" " in v for v in vals):
            raise SubmitError(f"--sweep {s}: expected KEY=V1,V2,... (values without spaces)")
        axes.append([f"{key}={v}" for v in vals])
    if axes:
        combos = [" ".join(c) for c in itertools.product(*axes)]
        lines = [f"{ln} {c}" for ln in lines for c in combos] if lines else combos
    if not lines:
        raise SubmitError("scaling: give the tasks with --sweep KEY=V1,V2,... (repeatable) or --list FILE")
    for ln in lines:
        for w in ln.split():
            if "=" not in w:
                raise SubmitError(f"scaling task '{ln}': '{w}' is not KEY.PATH=VALUE (or ranks=N)")
            if w.startswith("ranks="):
                if not w[6:].isdigit() or int(w[6:]) < 1:
                    raise SubmitError(f"scaling task '{ln}': {w}: ranks must be a positive integer")
    return lines


def template_values(prof: dict, name: str, config, overrides, run_root: Path) -> dict:
    """The placeholder values of the slurm/ templates (all but LIST, which only the scaling scripts use)."""
    limit = parse_time(prof["time_limit"])
    return {
        "NAME": name, "PARTITION": prof["partition"], "NODES": prof["nodes"],
        "RANKS_PER_NODE": prof["ranks_per_node"], "TIME_LIMIT": format_time(limit),
        "COLLECT_TIME_LIMIT": format_time(min(limit, COLLECT_TIME_S)),
        "SIGNAL_SECONDS": prof["signal_seconds"], "LOG_DIR": shlex.quote(str(run_root)),
        "SBATCH_EXTRA": _sbatch_extra(prof), "MODULES": _bash_words(prof["modules"]),
        "PARDEM": shlex.quote(_pardem_exe()), "PYTHON": shlex.quote(os.path.abspath(sys.executable)),
        "CONFIG": shlex.quote(os.path.abspath(config)),
        "SETS": _bash_words(w for o in overrides for w in ("--set", o)),
    }


class Submitter:
    """Runs (or, dry, prints) the sbatch commands; cancels what it submitted if a later one fails."""

    def __init__(self, dry_run: bool, run_root: Path, out=sys.stdout):
        self.dry = dry_run
        self.run_root = run_root
        self.out = out
        self.submitted = []
        self._fake = 0

    def submit(self, label: str, script: str, options: list[str]) -> str:
        cmd = ["sbatch", "--parsable", *options]
        if self.dry:
            self._fake += 1
            jid = f"<{label}>"
            print(f"{DRY_MARK} {label}: {' '.join(shlex.quote(c) for c in cmd)} < script", file=self.out)
            print(script, file=self.out)
            return jid
        env = {k: v for k, v in os.environ.items() if k not in ("PARDEM_RUN_DIR", "PARDEM_ARRAY_JOB_ID",
                                                                  "PARDEM_RESUBMITS")}
        try:
            r = subprocess.run(cmd, input=script, capture_output=True, text=True, env=env, timeout=120)
        except FileNotFoundError:
            raise SubmitError("sbatch not found: run pardem submit on a Slurm login node") from None
        except subprocess.TimeoutExpired:
            self.cancel_all()
            raise SubmitError(f"sbatch ({label}) did not answer in 120 s") from None
        if r.returncode != 0:
            self.cancel_all()
            msg = " ".join(r.stderr.strip().splitlines()) or f"exit status {r.returncode}"
            raise SubmitError(f"sbatch ({label}) refused the job: {msg}"
                              + (f"; cancelled {', '.join(self.submitted)}" if self.submitted else ""))
        jid = r.stdout.strip().split(";")[0]
        if not jid.isdigit():
            self.cancel_all()
            raise SubmitError(f"sbatch ({label}) answered '{r.stdout.strip()}', not a job id")
        self.submitted.append(jid)
        (self.run_root / f"{jid}-{label}.sbatch").write_text(script)   # what was submitted, for the record
        return jid

    def cancel_all(self):
        if self.submitted and not self.dry:
            subprocess.run(["scancel", *self.submitted], capture_output=True)


def submit_uniaxial_chain(sub: Submitter, values: dict, n_levels: int, run_dir=None) -> dict:
    """The uniaxial chain: fill → level array (``afterok``) → collect (``afterany``); returns their ids.

    ``run_dir``: the run directory of all three jobs (also given to the fill); None: the fill's own
    ``runs/<name>/<fill job id>``."""
    fill_opts = [f"--export=ALL,PARDEM_RUN_DIR={run_dir}"] if run_dir is not None else []
    ids = {"fill": sub.submit("fill", render("uniaxial_fill.sbatch", values), fill_opts)}
    run_dir = run_dir if run_dir is not None else sub.run_root / ids["fill"]
    export = f"--export=ALL,PARDEM_RUN_DIR={run_dir}"
    ids["levels"] = sub.submit("levels", render("uniaxial_level.sbatch", values),
                               [f"--array=0-{n_levels - 1}", f"--dependency=afterok:{ids['fill']}",
                                "--kill-on-invalid-dep=yes", export])
    ids["collect"] = sub.submit("collect", render("uniaxial_collect.sbatch", values),
                                [f"--dependency=afterany:{ids['levels']}", "--kill-on-invalid-dep=yes", export])
    return ids


def submit(workflow, config, profile_path=None, dry_run=False, overrides=(), name=None, sweeps=(), list_file=None,
           out=sys.stdout) -> dict:
    """Check everything, then fill and submit the workflow's scripts; returns {label: job id, ...}."""
    if workflow not in WORKFLOWS:
        raise SubmitError(f"unknown workflow '{workflow}' (choose one of: {', '.join(WORKFLOWS)})")
    prof = load_profile(profile_path)
    if workflow != "scaling" and (sweeps or list_file):
        raise SubmitError("--sweep and --list belong to the scaling workflow")
    info = _check_config(workflow, config, list(overrides))
    lines = sweep_lines(sweeps, list_file) if workflow == "scaling" else None
    if lines is not None:
        total = prof["nodes"] * prof["ranks_per_node"]
        for ln in lines:
            for w in ln.split():
                if w.startswith("ranks=") and int(w[6:]) > total:
                    raise SubmitError(f"scaling task '{ln}': {w} is more than the {total} ranks the profile asks "
                                      f"for (nodes x ranks_per_node)")
    name = re.sub(r"[^A-Za-z0-9_.-]", "_", name or Path(config).stem) or "pardem"
    submit_dir = Path.cwd()
    run_root = submit_dir / "runs" / name
    values = template_values(prof, name, config, overrides, run_root)
    if " " in str(run_root):
        raise SubmitError(f"{run_root}: the run directory must not contain spaces (sbatch --output)")
    if not dry_run:
        run_root.mkdir(parents=True, exist_ok=True)
    sub = Submitter(dry_run, run_root, out=out)
    report = sys.stderr if dry_run else out      # a dry run's stdout holds only the scripts
    ids = {}
    if workflow == "run":
        ids["run"] = sub.submit("run", render("run.sbatch", values), [])
        where = run_root / ids["run"]
        print(f"pardem: submitted run {ids['run']}; results in {where}; log {run_root}/slurm-{ids['run']}.out",
              file=report)
    elif workflow == "uniaxial":
        n = len(info["uniaxial"]["levels_kPa"])
        ids = submit_uniaxial_chain(sub, values, n)
        run_dir = run_root / ids["fill"]
        print(f"pardem: submitted uniaxial flow function: fill {ids['fill']}, levels {ids['levels']} "
              f"(array 0-{n - 1}), collect {ids['collect']}; results in {run_dir}", file=report)
    else:
        stamp = time.strftime("%Y%m%d-%H%M%S")
        list_path = run_root / f"sweep-{stamp}.txt"
        values["LIST"] = shlex.quote(str(list_path))
        if dry_run:
            print(f"{DRY_MARK} list file {list_path}\n" + "\n".join(lines), file=out)
        else:
            list_path.write_text("# pardem scaling sweep: one task per line (array index = line number - 1)\n"
                                 + "\n".join(lines) + "\n")
        ids["array"] = sub.submit("array", render("scaling_array.sbatch", values), [f"--array=0-{len(lines) - 1}"])
        ids["collect"] = sub.submit("collect", render("scaling_collect.sbatch", values),
                                    [f"--dependency=afterany:{ids['array']}", "--kill-on-invalid-dep=yes",
                                     f"--export=ALL,PARDEM_ARRAY_JOB_ID={ids['array']}"])
        print(f"pardem: submitted scaling sweep: array {ids['array']} ({len(lines)} tasks, list {list_path}), "
              f"collect {ids['collect']}; results in {run_root}/{ids['array']}_<task>, "
              f"CSV {run_root}/{ids['array']}_scaling.csv", file=report)
    if not dry_run:
        print(" ".join(ids.values()), file=out)
    return ids


# ---- the scaling collect step ----
SCALING_COLUMNS = ("task", "overrides", "status", "ranks", "bodies", "spheres", "steps", "simulated_time_s",
                   "wall_time_s", "steps_per_s", "body_steps_per_s", "rebuilds", "migrations",
                   "max_over_mean_bodies", "dt_s", "run_dir")


def collect_scaling(list_file, base, array_job, out_csv) -> dict:
    """``<base>/<array_job>_<k>/summary.json`` for every task k of the list → one CSV row each.
    Returns {"rows": [...], "missing": [task indices without a summary]}."""
    lines = [ln.strip() for ln in Path(list_file).read_text().splitlines()
             if ln.strip() and not ln.strip().startswith("#")]
    rows, missing = [], []
    for k, line in enumerate(lines):
        d = Path(base) / f"{array_job}_{k}"
        try:
            s = json.loads((d / "summary.json").read_text())
        except (OSError, json.JSONDecodeError):
            missing.append(k)
            continue
        wall = s.get("wall_time_s") or float("nan")
        rows.append({"task": k, "overrides": line, "status": s.get("status"), "ranks": s.get("ranks"),
                     "bodies": s.get("bodies"), "spheres": s.get("spheres"), "steps": s.get("steps"),
                     "simulated_time_s": s.get("simulated_time_s"), "wall_time_s": wall,
                     "steps_per_s": s.get("steps", 0) / wall, "body_steps_per_s": s.get("steps", 0) *
                     s.get("bodies", 0) / wall, "rebuilds": s.get("rebuilds"), "migrations": s.get("migrations"),
                     "max_over_mean_bodies": s.get("max_over_mean_bodies"), "dt_s": s.get("dt_s"),
                     "run_dir": str(d)})
    with open(out_csv, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=SCALING_COLUMNS)
        w.writeheader()
        w.writerows(rows)
    return {"rows": rows, "missing": missing}


def _main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m pardem.submit", description="helpers run inside pardem's Slurm jobs")
    sub = p.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("scaling-collect", help="gather a scaling array's summary.json files into a CSV")
    c.add_argument("--list", required=True)
    c.add_argument("--base", required=True, help="runs/<name> directory holding <array job>_<task>/")
    c.add_argument("--array-job", required=True)
    c.add_argument("--out", required=True)
    args = p.parse_args(argv)
    out = collect_scaling(args.list, args.base, args.array_job, args.out)
    print(f"pardem: {len(out['rows'])} task(s) in {args.out}")
    if out["missing"]:
        print(f"pardem: error: tasks {out['missing']} have no summary.json (failed, cancelled or unfinished); "
              f"{args.out} lacks them", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(_main())
