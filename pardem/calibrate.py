"""``pardem calibrate``: fit contact parameters of a uniaxial preset to a measured flow function
(and optionally a confined compression curve).

Each **evaluation** is one complete uniaxial run of the preset with the candidate parameters
(``--set KEY=VALUE`` for every fitted key, the measured consolidation stresses as
``uniaxial.levels_kPa`` and an explicit ``simulation.seed``), run through the split of
:mod:`pardem.protocols.uniaxial`: one ``pardem run --fill-only`` (fill and confined loading, one
saved state per level), then ``pardem run --level K`` for every level side by side, then the
levels are gathered with :func:`~pardem.protocols.uniaxial.collect`. Locally the parts run as
subprocesses on ``--jobs`` workers; with ``--slurm`` each evaluation is the fill → level array →
collect chain of :mod:`pardem.submit` with the evaluation's directory as its run directory.

Every evaluation lives in ``OUT/evals/<key>/``, where the key is a hash of the preset's text and
of all the ``--set`` words of the run (parameters, levels, seed, the user's overrides). A finished
evaluation (``objective.json``) is read back instead of run again, an interrupted one continues
from its checkpoints, and the search is deterministic (seeded design and optimiser), so a rerun
of the same command replays the finished evaluations and goes on where it stopped.

**Objective** (dimensionless, minimised)::

    J = RMS_flow**2 + RMS_compression**2
    RMS_flow**2 = sum_i w_i e_i**2 / sum_i w_i,   e_i = (sigma_u_sim,i - sigma_u_meas,i) / sigma_u_meas,i
    w_i = (sigma_u_meas,i / std_i)**2 where the file gives std_kPa, else 1

(a level the run did not reach or that failed counts as e_i = 1). The compression term
compares the confined loading curve of the run with the measured one at each measured point,
each error divided by the range the measured curve spans: ``sigma_kPa,porosity`` →
e = (porosity_sim - porosity_meas) / (max - min of porosity_meas) at the measured stress
(porosity changes by a few hundredths over a curve, so an error relative to the porosity itself
would hardly count); ``strain,sigma_kPa`` → e = (sigma_sim - sigma_meas) / max(sigma_meas) at the
measured strain (the simulated curve is held at its last value beyond its range);
RMS_compression is the root mean square of those e (0 without ``--compression``).

**Search**: ``bayes_opt`` (Bayesian optimisation, a Gaussian-process surrogate with expected
improvement) in the unit cube of the bounds, on ln J, after a seeded Latin-hypercube design.
**Best point**: the evaluated point with the lowest surrogate mean (so one lucky seed does not
win), evaluated again with ``--seeds`` insertion seeds (mean ± sd of J and σ_u). **Uncertainty**:
the half-width of each parameter over which J rises by the seed scatter of J at the best point
(sd_J: J cannot tell such parameters apart), from the objective's curvature there (the
Gauss-Newton Hessian of the residuals of the nearest evaluations, :func:`curvature_uncertainty`),
and the surrogate's own sd of ln J at the best point.
"""
from __future__ import annotations

import csv
import hashlib
import json
import math
import os
import signal
import subprocess
import sys
import time

import numpy as np

from pardem.config import ConfigError

FIT_DIGITS = 6              # candidate parameters are rounded to 6 significant digits (stable --set words)
EXTRA_SEED_STEP = 1         # repeated seeds at the best point: seed, seed + 1, seed + 2, ...
FAILED_LEVEL_ERROR = 1.0    # relative error counted for a level without a result
COMPRESSION_FORMS = {("sigma_kPa", "porosity"): "porosity", ("strain", "sigma_kPa"): "stress"}


class CalibrationError(ConfigError):
    """Refused calibration input (one line, before any run)."""


# ------------------------------------------------------------------ input
def read_compression(path: str, key: str = "--compression") -> dict:
    """A measured confined compression curve: a CSV with the columns ``sigma_kPa,porosity``
    (porosity against axial stress, kPa) or ``strain,sigma_kPa`` (axial stress against strain).
    Returns {"form": "porosity" | "stress", "x": ..., "y": ..., "label": file name}; refuses a
    missing file or column or a non-number with one line naming ``key``."""
    if not os.path.isfile(path):
        raise CalibrationError(f"{key}: no such file {path!r} (a CSV with columns sigma_kPa,porosity "
                               f"or strain,sigma_kPa)")
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    names = list(rows[0].keys()) if rows else []
    cols = next((c for c in COMPRESSION_FORMS if all(n in names for n in c)), None)
    if cols is None:
        raise CalibrationError(f"{key}: {path} has neither the columns sigma_kPa,porosity nor strain,sigma_kPa "
                               f"(columns: {', '.join(names) or 'none'})")
    from pardem.protocols.uniaxial import number_columns
    vals = number_columns(rows, cols, path, key)
    x, y = (vals[c] for c in cols)
    order = np.argsort(x, kind="stable")
    return {"form": COMPRESSION_FORMS[cols], "x": x[order], "y": y[order], "columns": list(cols),
            "label": os.path.splitext(os.path.basename(path))[0]}


def config_value(raw: dict, key: str):
    """The value at a dotted ``--set`` path (``contacts.0.k2``), or KeyError."""
    node = raw
    for p in key.split("."):
        if isinstance(node, list):
            if not p.isdigit() or int(p) >= len(node):
                raise KeyError(key)
            node = node[int(p)]
        elif isinstance(node, dict) and p in node:
            node = node[p]
        else:
            raise KeyError(key)
    return node


def parse_fit(raw: dict, text: str, preset: str) -> list[str]:
    """``--fit k1,k2,...``: dotted keys of the preset, each holding a number."""
    keys = [k.strip() for k in (text or "").split(",") if k.strip()]
    if not keys:
        raise CalibrationError("--fit: give at least one dotted key of the preset, e.g. contacts.0.k2,contacts.0.f0")
    if len(set(keys)) != len(keys):
        raise CalibrationError(f"--fit {text}: a key is named twice")
    for k in keys:
        try:
            v = config_value(raw, k)
        except KeyError:
            raise CalibrationError(f"--fit {k}: no such key in {preset}") from None
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise CalibrationError(f"--fit {k}: {preset} holds {v!r} there, not a number")
    return keys


def parse_bounds(text: str, keys: list[str]) -> list[tuple[float, float]]:
    """``--bounds LO:HI,LO:HI,...``: one finite range with LO < HI per fitted key, in --fit order."""
    items = [s.strip() for s in (text or "").split(",")]
    if text is None or not text.strip():
        raise CalibrationError(f"--bounds: give one LO:HI range per fitted key ({', '.join(keys)}), "
                               f"e.g. --bounds=2000:6000,-0.006:-0.001")
    if len(items) != len(keys):
        raise CalibrationError(f"--bounds {text}: {len(items)} range(s) for {len(keys)} fitted key(s) "
                               f"({', '.join(keys)}); give one LO:HI each")
    out = []
    for k, item in zip(keys, items):
        parts = item.split(":")
        try:
            lo, hi = (float(p) for p in parts) if len(parts) == 2 else (math.nan, math.nan)
        except ValueError:
            lo = hi = math.nan
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise CalibrationError(f"--bounds {item!r} ({k}): not LO:HI with two numbers")
        if not lo < hi:
            raise CalibrationError(f"--bounds {item!r} ({k}): empty range (LO must be below HI)")
        out.append((lo, hi))
    return out


def round_param(v: float) -> float:
    return float(f"{v:.{FIT_DIGITS}g}")


# ------------------------------------------------------------------ objective
def flow_errors(sim_sigma_u, measured: dict) -> dict:
    """Relative σ_u errors per measured row and their weighted RMS (see the module docstring).

    ``sim_sigma_u``: simulated σ_u (kPa) per measured row (NaN: no result → FAILED_LEVEL_ERROR)."""
    meas = np.asarray(measured["sigma_u_kPa"], float)
    sim = np.asarray(sim_sigma_u, float)
    e = np.where(np.isfinite(sim), (sim - meas) / meas, FAILED_LEVEL_ERROR)
    std = measured.get("std_kPa")
    w = (meas / np.asarray(std, float)) ** 2 if std is not None and np.all(np.asarray(std) > 0) else np.ones_like(e)
    return {"errors": e, "weights": w, "rms": float(math.sqrt(np.sum(w * e**2) / np.sum(w)))}


def monotone_envelope(x, y):
    """Points of a loading curve where x exceeds every earlier x (the curve as a function of x)."""
    keep, top = [], -math.inf
    for i, v in enumerate(x):
        if v > top:
            keep.append(i)
            top = v
    return np.asarray(x)[keep], np.asarray(y)[keep]


def compression_errors(loading: dict, compression: dict) -> dict:
    """Errors of the simulated confined loading curve at the measured points.

    ``loading``: {"sigma_kPa", "porosity", "strain"} arrays of the confined stages, in time order."""
    x_meas, y_meas = compression["x"], compression["y"]
    if len(loading["sigma_kPa"]) == 0:
        e = np.ones_like(y_meas)
    elif compression["form"] == "porosity":
        s, eta = monotone_envelope(loading["sigma_kPa"], loading["porosity"])
        scale = np.ptp(y_meas) if np.ptp(y_meas) > 0 else np.max(y_meas)     # the compaction measured
        e = (np.interp(x_meas, s, eta) - y_meas) / scale
    else:
        eps, s = monotone_envelope(loading["strain"], loading["sigma_kPa"])
        e = (np.interp(x_meas, eps, s) - y_meas) / np.max(np.abs(y_meas))
    return {"errors": e, "rms": float(math.sqrt(np.mean(e**2)))}


def objective(sim_sigma_u, measured, loading=None, compression=None) -> dict:
    """J and its terms for one evaluation (module docstring)."""
    flow = flow_errors(sim_sigma_u, measured)
    comp = compression_errors(loading, compression) if compression is not None else {"rms": 0.0, "errors": []}
    return {"objective": flow["rms"] ** 2 + comp["rms"] ** 2, "rms_flow": flow["rms"],
            "rms_compression": comp["rms"], "flow_errors": [float(x) for x in flow["errors"]],
            "compression_errors": [float(x) for x in comp["errors"]]}


def read_loading(run_dir: str) -> dict:
    """The confined loading curve of a uniaxial run (``loading_series.csv``, after first contact)."""
    out = {"sigma_kPa": [], "porosity": [], "strain": []}
    path = os.path.join(run_dir, "loading_series.csv")
    if os.path.exists(path):
        with open(path, newline="") as fh:
            for r in csv.DictReader(fh):
                if r.get("stage", "").startswith("confined") and float(r["strain"]) > 0:
                    out["sigma_kPa"].append(float(r["sigma_top_kPa"]))
                    out["porosity"].append(float(r["porosity"]))
                    out["strain"].append(float(r["strain"]))
    return {k: np.array(v) for k, v in out.items()}


# ------------------------------------------------------------------ evaluations
class Evaluation:
    """One uniaxial run of the preset at ``params`` (fitted key -> value) with insertion ``seed``."""

    def __init__(self, setup: "Setup", params: dict, seed: int, phase: str):
        self.setup = setup
        self.params = {k: round_param(v) for k, v in params.items()}
        self.seed = int(seed)
        self.phase = phase
        self.sets = ([f"{k}={v!r}" for k, v in self.params.items()]
                     + [f"uniaxial.levels_kPa={json.dumps(setup.levels)}", f"simulation.seed={self.seed}"]
                     + list(setup.overrides))
        key = hashlib.sha1((setup.preset_text + "\0" + "\0".join(self.sets)).encode()).hexdigest()[:12]
        self.dir = os.path.join(setup.out, "evals", f"e{key}_s{self.seed}")
        self.result = None

    def set_words(self) -> list[str]:
        return [w for s in self.sets for w in ("--set", s)]

    def load(self) -> dict | None:
        """The result of a finished evaluation (``objective.json``), or None. The objective is
        computed again from the stored σ_u and loading curve, so that a rerun with other measured
        files (same levels) reuses the runs."""
        p = os.path.join(self.dir, "objective.json")
        if self.result is None and os.path.exists(p):
            with open(p) as fh:
                stored = json.load(fh)
            loading = ({k: np.array(v) for k, v in stored["loading"].items()} if stored.get("loading")
                       else read_loading(self.dir))
            self.record(stored["sigma_u_kPa"], loading, stored.get("filled", self.fill() is not None))
        return self.result

    def fill(self) -> dict | None:
        p = os.path.join(self.dir, "fill.json")
        if not os.path.exists(p):
            return None
        with open(p) as fh:
            return json.load(fh)

    def level_done(self, k: int) -> bool:
        ld = os.path.join(self.dir, f"level_{k}")
        return any(os.path.exists(os.path.join(ld, f)) for f in ("result.json", "unstable.json"))

    def finish(self) -> dict:
        """Gather the levels and compute the objective; written to ``objective.json``."""
        from pardem.protocols.uniaxial import collect
        st = self.setup
        sigma_u = {}
        fill = self.fill()
        if fill is not None:
            out = collect([self.dir], plot=False)
            for r in out["levels"]:
                sigma_u[int(r["level"])] = float(r["sigma_u_kPa"])
        by_level = [sigma_u.get(k, math.nan) for k in range(len(st.levels))]
        return self.record(by_level, read_loading(self.dir), fill is not None)

    def record(self, by_level: list, loading: dict, filled: bool = True) -> dict:
        """Store the objective of simulated σ_u per level (kPa, NaN: none) and a loading curve."""
        st = self.setup
        rows = [by_level[st.levels.index(float(s1))] for s1 in st.measured["sigma1_kPa"]]
        res = objective(rows, st.measured, loading, st.compression)
        res.update(params=self.params, seed=self.seed, phase=self.phase, sigma_u_kPa=list(by_level),
                   status="ok" if filled and all(math.isfinite(v) for v in by_level) else "failed",
                   filled=bool(filled), loading={k: np.asarray(v).tolist() for k, v in loading.items()})
        os.makedirs(self.dir, exist_ok=True)
        with open(os.path.join(self.dir, "objective.json"), "w") as fh:
            json.dump(res, fh, indent=1)
        self.result = res
        return res

    def start(self):
        os.makedirs(self.dir, exist_ok=True)
        with open(os.path.join(self.dir, "calibrate_eval.json"), "w") as fh:
            json.dump({"preset": preset_path(self.setup), "params": self.params, "seed": self.seed,
                       "sets": self.sets}, fh, indent=1)


def preset_path(setup) -> str:
    return os.path.abspath(setup.preset)


class Setup:
    """The checked input of one calibration."""

    def __init__(self, preset, measured, compression, fit, bounds, out, overrides=(), budget=10, seeds=3,
                 n_initial=None, search_seed=None):
        from pardem import config
        from pardem.protocols.uniaxial import expand, read_measured
        self.preset = preset
        try:
            with open(preset) as fh:
                self.preset_text = fh.read()
        except OSError:
            raise CalibrationError(f"{preset}: no such preset file") from None
        raw = config.load_raw(preset, list(overrides))
        if "uniaxial" not in raw:
            raise CalibrationError(f"{preset}: not a uniaxial preset (no [uniaxial] table)")
        self.measured = read_measured(measured, "--measured")
        self.measured_path = os.path.abspath(measured)
        self.compression = read_compression(compression) if compression else None
        self.compression_path = os.path.abspath(compression) if compression else None
        self.keys = parse_fit(raw, fit, preset)
        self.bounds = parse_bounds(bounds, self.keys)
        if not isinstance(budget, int) or budget < 1:
            raise CalibrationError(f"--budget {budget}: must be a positive number of evaluations")
        if not isinstance(seeds, int) or seeds < 1:
            raise CalibrationError(f"--seeds {seeds}: must be a positive number of seeds (3 or more for a spread)")
        if np.any(self.measured["sigma_u_kPa"] <= 0) or np.any(self.measured["sigma1_kPa"] <= 0):
            raise CalibrationError(f"--measured {measured}: sigma1_kPa and sigma_u_kPa must be positive")
        if "std_kPa" in self.measured and np.any(self.measured["std_kPa"] <= 0):
            raise CalibrationError(f"--measured {measured}: std_kPa must be positive where given")
        self.levels = sorted({float(x) for x in self.measured["sigma1_kPa"]})
        if self.compression is not None and self.compression["form"] == "porosity" \
                and self.compression["x"].max() > max(self.levels):
            raise CalibrationError(f"--compression {compression}: sigma_kPa reaches {self.compression['x'].max():g} "
                                   f"kPa, above the highest consolidation level {max(self.levels):g} kPa that the "
                                   f"confined loading reaches")
        self.overrides = list(overrides)
        self.seed = int(raw.get("simulation", {}).get("seed", 0))
        # the preset must expand at a corner of the bounds and at the levels (refused here, not in a job)
        probe = config.apply_overrides(raw, [f"{k}={lo!r}" for k, (lo, _) in zip(self.keys, self.bounds)]
                                       + [f"uniaxial.levels_kPa={json.dumps(self.levels)}"])
        expand(probe)
        self.out = out
        self.budget = budget
        self.n_seeds = seeds
        self.n_initial = min(budget, n_initial or max(2, min(len(self.keys) + 2, budget // 2)))
        self.search_seed = self.seed if search_seed is None else search_seed

    def to_params(self, u) -> dict:
        return {k: lo + float(x) * (hi - lo) for k, (lo, hi), x in zip(self.keys, self.bounds, u)}

    def to_unit(self, params: dict) -> np.ndarray:
        return np.array([(params[k] - lo) / (hi - lo) for k, (lo, hi) in zip(self.keys, self.bounds)])


# ------------------------------------------------------------------ running
def _cli(*args) -> list[str]:
    return [sys.executable, "-m", "pardem.cli", *args]


class LocalRunner:
    """Runs the parts of evaluations as subprocesses, at most ``jobs`` at a time: each fill, then
    its levels side by side; then gathers each evaluation. SIGINT/SIGTERM are passed to the parts
    (they checkpoint) and end the calibration with :class:`Interrupted`."""

    def __init__(self, jobs: int = 1, log=print):
        self.jobs = max(1, int(jobs))
        self.log = log

    def _command(self, ev: Evaluation, level=None) -> list[str]:
        from pardem.io.checkpoint import find_checkpoint
        part = ev.dir if level is None else os.path.join(ev.dir, f"level_{level}")
        args = ["run", preset_path(ev.setup), "--out", ev.dir] + (["--fill-only"] if level is None
                                                              else ["--level", str(level)])
        if find_checkpoint(part) is not None:
            args += ["--restart", ev.dir]           # continue the interrupted part
        return _cli(*args, *ev.set_words())

    def run(self, evals: list[Evaluation]):
        todo = [e for e in evals if e.load() is None]
        queue = []                                   # (evaluation, level or None)
        for ev in todo:
            ev.start()
            fill = ev.fill()
            if fill is None:
                queue.append((ev, None))
            else:
                queue += [(ev, s["level"]) for s in fill["saved"] if not ev.level_done(s["level"])]
        running = []                                 # (Popen, evaluation, level, log file)
        waiting = {id(e): e for e in todo}
        stop = {"signal": None}

        def on_signal(signum, _frame):
            stop["signal"] = signum
            for p, *_ in running:
                if p.poll() is None:
                    p.send_signal(signal.SIGTERM)    # the stage checkpoints and exits 75
        old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        env = dict(os.environ, NUMBA_NUM_THREADS=os.environ.get("NUMBA_NUM_THREADS", "1"),
                   OMP_NUM_THREADS=os.environ.get("OMP_NUM_THREADS", "1"))
        try:
            while queue or running:
                while queue and len(running) < self.jobs and stop["signal"] is None:
                    ev, level = queue.pop(0)
                    name = "fill" if level is None else f"level_{level}"
                    logf = open(os.path.join(ev.dir, f"calibrate_{name}.log"), "ab")
                    p = subprocess.Popen(self._command(ev, level), stdout=logf, stderr=subprocess.STDOUT, env=env,
                                         start_new_session=True)
                    running.append((p, ev, level, logf))
                if stop["signal"] is not None and not running:
                    break
                time.sleep(0.2)
                for item in list(running):
                    p, ev, level, logf = item
                    if p.poll() is None:
                        continue
                    running.remove(item)
                    logf.close()
                    if stop["signal"] is not None:
                        continue
                    if p.returncode not in (0, 1):
                        self.log(f"pardem: warning: evaluation {os.path.basename(ev.dir)}: "
                                 f"{'fill' if level is None else f'level {level}'} exited {p.returncode} "
                                 f"(log {logf.name})")
                    if level is None:
                        fill = ev.fill()
                        if fill is not None:
                            queue[:0] = [(ev, s["level"]) for s in fill["saved"] if not ev.level_done(s["level"])]
                    if not any(e is ev for _, e, *_ in running) and not any(e is ev for e, _ in queue):
                        self._finish(ev)
                        waiting.pop(id(ev), None)
            for ev in list(waiting.values()):
                if stop["signal"] is None:
                    self._finish(ev)
        finally:
            for s, h in old.items():
                signal.signal(s, h)
        if stop["signal"] is not None:
            from pardem.protocols.stages import Interrupted
            raise Interrupted("calibration interrupted; finished evaluations are kept and interrupted ones "
                              "continue from their checkpoints: run the same command again", "")

    def _finish(self, ev):
        res = ev.finish()
        self.log(f"pardem: evaluation {_describe(ev)}: J = {res['objective']:.4g} "
                 f"(RMS flow {res['rms_flow']:.3g}, compression {res['rms_compression']:.3g})"
                 + ("" if res["status"] == "ok" else " [failed levels]"))


class SlurmRunner:
    """Each evaluation as the fill → level array → collect chain of :mod:`pardem.submit` in its own
    run directory; waits (``squeue``) until the batch's jobs have left the queue, then gathers.
    ``dry_run``: prints the chains of the first batch and stops (:class:`DryRunDone`)."""

    def __init__(self, profile: str, dry_run=False, poll_s=30.0, log=print, out=None):
        from pardem.submit import load_profile
        self.profile = load_profile(profile)
        self.dry = dry_run
        self.poll_s = poll_s
        self.log = log
        self.out = out

    def run(self, evals: list[Evaluation]):
        from pathlib import Path

        from pardem.submit import Submitter, submit_uniaxial_chain, template_values
        todo = [e for e in evals if e.load() is None]
        if not todo:
            return
        root = Path(todo[0].setup.out) / "slurm"
        if not self.dry:
            root.mkdir(parents=True, exist_ok=True)
        sub = Submitter(self.dry, root, out=self.out or sys.stdout)
        ids = []
        for ev in todo:
            if not self.dry:
                ev.start()
            values = template_values(self.profile, "calibrate", preset_path(ev.setup), ev.sets, root)
            chain = submit_uniaxial_chain(sub, values, len(ev.setup.levels), Path(ev.dir).resolve())
            ids += list(chain.values())
            self.log(f"pardem: submitted evaluation {_describe(ev)}: jobs {', '.join(chain.values())}")
        if self.dry:
            raise DryRunDone(f"dry run: printed the job chains of {len(todo)} evaluation(s); nothing submitted")
        from pardem.submit import SubmitError
        errors = 0
        while True:                    # until the batch's jobs have left the queue
            try:
                r = subprocess.run(["squeue", "-h", "-o", "%i", "-j", ",".join(ids)], capture_output=True,
                                   text=True, timeout=120)
            except (FileNotFoundError, subprocess.TimeoutExpired) as exc:
                raise SubmitError(f"squeue: {exc}; the submitted jobs go on: rerun the command to continue") from None
            if (r.returncode == 0 and not r.stdout.strip()) or "Invalid job id" in r.stderr:
                break
            errors = errors + 1 if r.returncode != 0 else 0
            if errors >= 5:
                raise SubmitError(f"squeue failed 5 times ({r.stderr.strip()}); the submitted jobs go on: "
                                  f"rerun the command to continue")
            time.sleep(self.poll_s)
        for ev in todo:
            res = ev.finish()
            self.log(f"pardem: evaluation {_describe(ev)}: J = {res['objective']:.4g}")


class DryRunDone(Exception):
    pass


def _describe(ev: Evaluation) -> str:
    return ", ".join(f"{k.split('.')[-1]} = {v:.6g}" for k, v in ev.params.items()) + f", seed {ev.seed}"


# ------------------------------------------------------------------ search
class Search:
    """Bayesian optimisation (``bayes_opt``) of ln J over the unit cube of the bounds."""

    def __init__(self, n_dim: int, seed: int):
        from bayes_opt import BayesianOptimization, acquisition
        from sklearn.gaussian_process.kernels import ConstantKernel, Matern, WhiteKernel
        self.n_dim = n_dim
        self.seed = seed
        self.opt = BayesianOptimization(f=None, pbounds={f"u{i}": (0.0, 1.0) for i in range(n_dim)},
                                        acquisition_function=acquisition.ExpectedImprovement(xi=0.01),
                                        random_state=seed, allow_duplicate_points=True, verbose=0)
        # anisotropic Matern surrogate with a learnt noise term (insertion-seed scatter)
        kernel = (ConstantKernel(1.0, (1e-3, 1e3)) * Matern(length_scale=[0.3] * n_dim,
                                                               length_scale_bounds=(0.05, 20.0), nu=2.5)
                  + WhiteKernel(1e-2, (1e-6, 1.0)))
        self.opt.set_gp_params(kernel=kernel, normalize_y=True, n_restarts_optimizer=3)
        self.points: list[np.ndarray] = []
        self.values: list[float] = []

    def initial(self, n: int) -> list[np.ndarray]:
        from scipy.stats import qmc
        return list(qmc.LatinHypercube(d=self.n_dim, seed=self.seed).random(n))

    def tell(self, u, J: float):
        u = np.asarray(u, float)
        self.points.append(u)
        self.values.append(J)
        self.opt.register(params=self._params(u)[0], target=-math.log(max(J, 1e-12)))

    def suggest(self) -> np.ndarray:
        s = self.opt.suggest()
        return np.array([s[f"u{i}"] for i in range(self.n_dim)])

    def _params(self, u):
        return [{f"u{i}": float(x) for i, x in enumerate(row)} for row in np.atleast_2d(u)]

    def fit(self):
        """Fit the surrogate to every point told so far."""
        self.opt.predict(self._params(self.points[:1]), fit_gp=True)

    def predict(self, u) -> tuple[np.ndarray, np.ndarray]:
        """Surrogate J (exp of the mean of ln J) and the sd of ln J at the points ``u`` (n, d)."""
        mean, sd = self.opt.predict(self._params(u), return_std=True, fit_gp=False)
        return np.exp(-np.asarray(mean)), np.asarray(sd)


def residuals(setup: "Setup", result: dict) -> np.ndarray:
    """The residual vector r of one evaluation, J = |r|^2: sqrt(w_i / sum w) e_i for the flow
    function, e_j / sqrt(n) for the n compression points."""
    w = flow_errors(setup.measured["sigma_u_kPa"], setup.measured)["weights"]
    r = [np.sqrt(w / w.sum()) * np.asarray(result["flow_errors"])]
    if result["compression_errors"]:
        c = np.asarray(result["compression_errors"])
        r.append(c / math.sqrt(len(c)))
    return np.concatenate(r)


def curvature_uncertainty(setup: "Setup", evals: list, u_best, dJ: float) -> dict:
    """Half-widths (parameter units) over which J rises by ``dJ`` around the best point, from the
    objective's curvature there: the residuals of the evaluations nearest to it (at least 2 d + 2)
    are fitted linearly, r ≈ r0 + G (u - u_best) (u: the unit cube of the bounds), the Gauss-Newton
    Hessian is H = 2 G^T G, and the half-width of parameter i is sqrt(2 dJ (H^-1)_ii) (the other
    parameters free). NaN where H is singular (the data do not determine the parameters)."""
    d = len(u_best)
    U = np.array([setup.to_unit(e.params) for e in evals])
    R = np.array([residuals(setup, e.result) for e in evals])
    near = np.argsort(np.linalg.norm(U - u_best, axis=1), kind="stable")[: max(2 * d + 2, 6)]
    A = np.hstack([np.ones((len(near), 1)), U[near] - u_best])
    coef, *_ = np.linalg.lstsq(A, R[near], rcond=None)
    G = coef[1:].T                                     # (n residuals, d)
    H = 2 * G.T @ G
    spans = np.array([hi - lo for lo, hi in setup.bounds])
    if np.linalg.matrix_rank(H, tol=1e-12 * max(np.abs(H).max(), 1e-300)) < d:
        half = np.full(d, math.nan)
    else:
        half = np.sqrt(2 * dJ * np.diag(np.linalg.inv(H))) * spans
    return {"half_width": half.tolist(), "hessian_unit": H.tolist(), "dJ": dJ, "points": len(near)}


# ------------------------------------------------------------------ the calibration
def calibrate(setup: Setup, runner, log=print) -> dict:
    """Run (or continue) the calibration; writes OUT/evaluations.csv, OUT/calibration.json, OUT/plots/."""
    os.makedirs(setup.out, exist_ok=True)
    search = Search(len(setup.keys), setup.search_seed)
    evals: list[Evaluation] = []

    def run(batch):
        runner.run(batch)
        for ev in batch:
            evals.append(ev)
            search.tell(setup.to_unit(ev.params), ev.result["objective"])
        write_table(setup, evals)

    init = [Evaluation(setup, setup.to_params(u), setup.seed, "initial") for u in search.initial(setup.n_initial)]
    run(init)
    while len(evals) < setup.budget:
        run([Evaluation(setup, setup.to_params(search.suggest()), setup.seed, "search")])
    search.fit()
    u_all = np.array([setup.to_unit(e.params) for e in evals])
    J_surr, _ = search.predict(u_all)
    best = evals[int(np.argmin(J_surr))]
    repeats = [best] + [Evaluation(setup, best.params, setup.seed + EXTRA_SEED_STEP * i, "seed")
                        for i in range(1, setup.n_seeds)]
    runner.run(repeats[1:])
    evals += repeats[1:]
    write_table(setup, evals)
    Js = np.array([e.result["objective"] for e in repeats])
    su = np.array([e.result["sigma_u_kPa"] for e in repeats], float)
    sd_J = float(np.std(Js, ddof=1)) if len(Js) > 1 else math.nan
    u_best = setup.to_unit(best.params)
    J_best_surr, sd_lnJ = search.predict(u_best[None, :])
    dJ = sd_J if math.isfinite(sd_J) and sd_J > 0 else float(J_best_surr[0] * sd_lnJ[0])
    unc = curvature_uncertainty(setup, [e for e in evals if e.result["status"] == "ok"], u_best, dJ)
    result = {
        "keys": setup.keys, "bounds": setup.bounds, "levels_kPa": setup.levels,
        "best": best.params, "best_run_dir": best.dir,
        "uncertainty_half_width": dict(zip(setup.keys, unc["half_width"])),
        "surrogate_J_at_best": float(J_best_surr[0]), "surrogate_sd_lnJ_at_best": float(sd_lnJ[0]),
        "hessian_unit_cube": unc["hessian_unit"], "tolerance_dJ": dJ,
        "seeds": [e.seed for e in repeats],
        "objective_mean": float(np.mean(Js)), "objective_sd": sd_J,
        "rms_flow_mean": float(np.mean([e.result["rms_flow"] for e in repeats])),
        "rms_compression_mean": float(np.mean([e.result["rms_compression"] for e in repeats])),
        "sigma_u_kPa_mean": np.nanmean(su, axis=0).tolist(),
        "sigma_u_kPa_sd": (np.nanstd(su, axis=0, ddof=1).tolist() if len(repeats) > 1 else [math.nan] * su.shape[1]),
        "evaluations": len(evals), "search_evaluations": setup.budget,
        "optimiser": "bayes_opt (Gaussian process, expected improvement) on ln J after a Latin hypercube",
    }
    with open(os.path.join(setup.out, "calibration.json"), "w") as fh:
        json.dump(result, fh, indent=1)
    plot_calibration(setup, evals, repeats, search, result)
    for k in setup.keys:
        hw = result["uncertainty_half_width"][k]
        log(f"pardem: best {k} = {best.params[k]:.6g} ± {hw:.3g}")
    log(f"pardem: J = {result['objective_mean']:.4g} ± {sd_J:.3g} over seeds {result['seeds']} "
        f"(RMS flow {result['rms_flow_mean']:.3g}, compression {result['rms_compression_mean']:.3g}); "
        f"results in {setup.out}")
    return result


TABLE_HEAD = ("index", "phase", "seed", "objective", "rms_flow", "rms_compression", "status", "run_dir")


def write_table(setup: Setup, evals: list[Evaluation]):
    """OUT/evaluations.csv: one row per evaluation, in the order they were made."""
    path = os.path.join(setup.out, "evaluations.csv")
    levels = [f"sigma_u_kPa_at_{s:g}" for s in setup.levels]
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(list(TABLE_HEAD[:3]) + setup.keys + list(TABLE_HEAD[3:7]) + levels + ["run_dir"])
        for i, e in enumerate(evals):
            r = e.result
            w.writerow([i, e.phase, e.seed] + [f"{e.params[k]:.6g}" for k in setup.keys]
                       + [f"{r['objective']:.6g}", f"{r['rms_flow']:.6g}", f"{r['rms_compression']:.6g}", r["status"]]
                       + [f"{v:.6g}" for v in r["sigma_u_kPa"]] + [os.path.relpath(e.dir, setup.out)])


# ------------------------------------------------------------------ charts
def _save(fig, ax, path, xlabel, ylabel, title):
    import matplotlib.pyplot as plt
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_calibration(setup: Setup, evals, repeats, search: Search, result: dict):
    """OUT/plots/: flow_function.png (measured against calibrated, mean ± sd over the seeds),
    compression.png (with --compression), convergence.png (J per evaluation and the best so far),
    objective_pairs.png (the surrogate J over each pair of parameters, the others at the best
    point, with the evaluations)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    pdir = os.path.join(setup.out, "plots")
    os.makedirs(pdir, exist_ok=True)
    m = setup.measured

    fig, ax = plt.subplots(figsize=(6, 4.2))
    ax.errorbar(m["sigma1_kPa"], m["sigma_u_kPa"], yerr=m.get("std_kPa"), fmt="ks", capsize=3,
                label=f"measured ({m['label']})")
    ax.errorbar(setup.levels, result["sigma_u_kPa_mean"], yerr=result["sigma_u_kPa_sd"], fmt="o-", color="C0",
                capsize=3, label=f"calibrated ({len(repeats)} seed{'s' if len(repeats) > 1 else ''}, mean ± sd)")
    _save(fig, ax, os.path.join(pdir, "flow_function.png"), "consolidation stress σ1 (kPa)",
          "unconfined strength σ_u (kPa)", "Flow function: measured and calibrated")

    c = setup.compression
    if c is not None:
        fig, ax = plt.subplots(figsize=(6, 4.2))
        ax.plot(c["x"], c["y"], "ks", label=f"measured ({c['label']})")
        for i, e in enumerate(repeats):
            lo = read_loading(e.dir)
            x, y = ((lo["sigma_kPa"], lo["porosity"]) if c["form"] == "porosity" else (lo["strain"], lo["sigma_kPa"]))
            ax.plot(x, y, "-", color="C0", alpha=0.8, lw=1, label="calibrated (each seed)" if i == 0 else None)
        _save(fig, ax, os.path.join(pdir, "compression.png"), c["columns"][0], c["columns"][1],
              "Confined compression: measured and calibrated")

    searched = [e for e in evals if e.phase != "seed"]
    J = np.array([e.result["objective"] for e in searched])
    fig, ax = plt.subplots(figsize=(6, 4.2))
    ax.semilogy(np.arange(1, len(J) + 1), J, "o", color="C0", label="evaluation")
    ax.semilogy(np.arange(1, len(J) + 1), np.minimum.accumulate(J), "k-", label="best so far")
    if len(repeats) > 1:
        ax.axhspan(max(result["objective_mean"] - result["objective_sd"], 1e-12),
                   result["objective_mean"] + result["objective_sd"], color="C1", alpha=0.3,
                   label="best point over seeds (mean ± sd)")
    ax.axvline(setup.n_initial + 0.5, color="0.6", ls=":", lw=1)
    _save(fig, ax, os.path.join(pdir, "convergence.png"), "evaluation", "objective J",
          "Convergence (left of the dotted line: initial design)")

    d = len(setup.keys)
    pairs = [(i, j) for i in range(d) for j in range(i + 1, d)] or [(0, None)]
    fig, axes = plt.subplots(1, len(pairs), figsize=(5.2 * len(pairs), 4.4), squeeze=False)
    u_best = setup.to_unit(result["best"])
    pts = np.array([setup.to_unit(e.params) for e in searched])
    g = np.linspace(0, 1, 41)
    for ax, (i, j) in zip(axes[0], pairs):
        (lo_i, hi_i) = setup.bounds[i]
        if j is None:                       # one parameter: J against it
            u = np.tile(u_best, (len(g), 1))
            u[:, i] = g
            ax.semilogy(lo_i + g * (hi_i - lo_i), search.predict(u)[0], "-", color="C0", label="surrogate")
            ax.semilogy(lo_i + pts[:, i] * (hi_i - lo_i), J, "ko", label="evaluations")
            ax.set_xlabel(setup.keys[i])
            ax.set_ylabel("objective J")
            ax.legend(fontsize=7)
            continue
        (lo_j, hi_j) = setup.bounds[j]
        gi, gj = np.meshgrid(g, g, indexing="ij")
        u = np.tile(u_best, (gi.size, 1))
        u[:, i], u[:, j] = gi.ravel(), gj.ravel()
        Z = np.log10(search.predict(u)[0]).reshape(gi.shape)
        cs = ax.contourf(lo_i + gi * (hi_i - lo_i), lo_j + gj * (hi_j - lo_j), Z, levels=20, cmap="viridis")
        fig.colorbar(cs, ax=ax, label="log10 J (surrogate)")
        ax.scatter(lo_i + pts[:, i] * (hi_i - lo_i), lo_j + pts[:, j] * (hi_j - lo_j), c="w", edgecolors="k",
                   s=25, label="evaluations")
        ax.plot(result["best"][setup.keys[i]], result["best"][setup.keys[j]], "r*", ms=12, label="best")
        ax.set_xlabel(setup.keys[i])
        ax.set_ylabel(setup.keys[j])
        ax.legend(fontsize=7)
    fig.suptitle("Objective over each pair of parameters (others at the best point)")
    fig.tight_layout()
    fig.savefig(os.path.join(pdir, "objective_pairs.png"), dpi=110)
    plt.close(fig)


# ------------------------------------------------------------------ command line
def add_arguments(p):
    """Options of ``pardem calibrate`` (pardem.cli)."""
    p.add_argument("preset", help="uniaxial preset TOML file (its levels are replaced by the measured sigma1_kPa)")
    p.add_argument("--measured", required=True, metavar="FLOW.csv",
                   help="measured flow function: sigma1_kPa,sigma_u_kPa[,std_kPa] (as pardem collect --measured)")
    p.add_argument("--compression", metavar="CURVE.csv",
                   help="measured confined compression curve: sigma_kPa,porosity or strain,sigma_kPa")
    p.add_argument("--fit", required=True, metavar="KEY,KEY,...",
                   help="dotted keys of the preset to fit, e.g. contacts.0.k2,contacts.0.f0")
    p.add_argument("--bounds", required=True, metavar="LO:HI,...",
                   help="one LO:HI range per --fit key, in order; write --bounds=... when the first is negative")
    p.add_argument("--out", required=True, help="calibration directory (evals/, evaluations.csv, "
                                                "calibration.json, plots/); rerun the command to continue")
    p.add_argument("--budget", type=int, default=10, help="search evaluations, initial design included (default 10)")
    p.add_argument("--seeds", type=int, default=3,
                   help="insertion seeds evaluated at the best point, the search's own included (default 3)")
    p.add_argument("--initial", type=int, help="evaluations of the initial Latin-hypercube design "
                                               "(default: number of keys + 2, at most half the budget)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY.PATH=VALUE",
                   help="configuration override for every evaluation (repeatable)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--jobs", type=int, default=1, help="local workers: parts of evaluations run side by side")
    g.add_argument("--slurm", action="store_true", help="run every evaluation as a Slurm job chain (--profile)")
    p.add_argument("--profile", metavar="SITE.toml", help="site profile for --slurm (see pardem submit)")
    p.add_argument("--dry-run", action="store_true", help="with --slurm: print the first job chains, submit nothing")


def main(args) -> int:
    """``pardem calibrate``: 0 done, 2 refused input (one line), 75 interrupted (rerun to continue)."""
    from pardem.protocols.stages import Interrupted

    def err(msg):
        print(f"pardem: error: {msg}", file=sys.stderr, flush=True)
        return 2
    try:
        if args.jobs is not None and args.jobs < 1:
            raise CalibrationError(f"--jobs {args.jobs}: must be a positive number of workers")
        if (args.profile or args.dry_run) and not args.slurm:
            raise CalibrationError("--profile and --dry-run belong to --slurm")
        setup = Setup(args.preset, args.measured, args.compression, args.fit, args.bounds, args.out,
                      overrides=args.overrides, budget=args.budget, seeds=args.seeds, n_initial=args.initial)
        runner = (SlurmRunner(args.profile, dry_run=args.dry_run) if args.slurm
                  else LocalRunner(args.jobs))
        import bayes_opt  # noqa: F401  (fail here, before any run, if the optimiser is missing)
    except ValueError as exc:            # CalibrationError, ConfigError, SubmitError
        return err(exc)
    except ImportError as exc:
        return err(f"pardem calibrate needs the bayesian-optimization package ({exc}); "
                   f"install pardem's dependencies (make setup)")
    try:
        calibrate(setup, runner)
    except Interrupted as exc:
        print(f"pardem: {exc}", file=sys.stderr, flush=True)
        return 75
    except DryRunDone as exc:
        print(f"pardem: {exc}", file=sys.stderr, flush=True)
        return 0
    except ValueError as exc:            # SubmitError from sbatch: one line
        return err(exc)
    return 0
