"""Simulation results: the recorded arrays, the configuration, metrics, save and load."""

from __future__ import annotations

import dataclasses
import json
import os
import zipfile
import zlib
from dataclasses import dataclass, field, fields
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from ._io import write_atomic
from ._source import source_hash
from .exceptions import ResultFileError

__all__ = ["EARLY_END", "STATUSES", "SimulationResult", "bound_ratio", "package_versions", "source_hash"]

#: How a run can end: ``completed``; early (exit code 3 on the command line) with
#: ``constraint_violated`` (an accepted state has |e1_i| >= b_i), ``diverged`` (non-finite or
#: runaway state), ``step_too_small`` (the adaptive integrator needed a step below its floor),
#: ``step_failed`` (an RK4 stage left the barrier's domain), ``max_steps_reached`` (the adaptive
#: integrator used its budget of steps, ``max_steps``, before the duration),
#: ``velocity_limit_exceeded`` (a velocity-limited run with ``stop_on_violation``: a recorded |q'_i|
#: reached v_max,i); or ``interrupted`` (Ctrl-C).
STATUSES = (
    "completed",
    "constraint_violated",
    "diverged",
    "step_too_small",
    "step_failed",
    "max_steps_reached",
    "velocity_limit_exceeded",
    "interrupted",
)
#: The statuses of a run that ended before its duration for a reason of its own.
EARLY_END = (
    "constraint_violated", "diverged", "step_too_small", "step_failed", "max_steps_reached", "velocity_limit_exceeded"
)  # fmt: skip
_FORMAT = "nlinkbln-result-1"
_ARRAYS = ("t", "q", "dq", "qd", "dqd", "e1", "e2", "tau", "dtau", "fdis", "dq_hat", "weight_norms", "bound", "z_final")
#: Arrays a result holds only for some runs (a time-varying barrier's k_a, k_b).
_OPTIONAL = ("ka", "kb")
#: The arrays with one row per sample.
_CUT = ("t", "q", "dq", "qd", "dqd", "e1", "e2", "tau", "dtau", "fdis", "dq_hat", "weight_norms")


def package_versions() -> dict[str, str]:
    """Versions of nlinkbln and the packages that shape a result, plus nlinkbln's :func:`source_hash`."""
    out = {}
    for name in ("nlinkbln", "pin", "numpy", "numba", "example-robot-data-loaders"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    out["nlinkbln-source"] = source_hash()
    return out


def _savez_fast(fh: Any, arrays: dict[str, np.ndarray]) -> None:
    """``np.savez_compressed`` at zlib level 1: the same .npz (``np.load`` reads it), written in
    about half the time (0.08 s against 0.14 s for a 20 s paper run; 5 % larger)."""
    from numpy.lib import format as npformat

    with zipfile.ZipFile(fh, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=1) as zf:
        for name, a in arrays.items():
            with zf.open(name + ".npy", "w", force_zip64=True) as f:
                npformat.write_array(f, np.asanyarray(a), allow_pickle=False)


def bound_ratio(e1: np.ndarray, ka: np.ndarray, kb: np.ndarray) -> np.ndarray:
    """e1 over the bound of the side it is on: e1 / k_b for e1 > 0, -e1 / k_a otherwise (|e1|/b for
    a symmetric barrier); >= 1 is outside."""
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(e1 > 0, e1 / kb, -e1 / ka)


@dataclass(eq=False)
class SimulationResult:
    """One run, sampled every ``record_every`` steps.

    Arrays have one row per sample: ``t`` (m,) [s]; ``q``, ``dq``, ``qd``, ``dqd`` (m, n);
    ``e1 = q - q_d``, ``e2 = x2 - alpha`` (with the observer's x2 for output feedback);
    ``tau`` the commanded torque, ``dtau`` the torque the joint receives (after the deadzone and the
    effort limit, sat(D(tau))), ``fdis``
    the disturbance, ``dq_hat`` the velocity the controller used (the observer estimate for
    output feedback, dq otherwise); ``weight_norms`` (m, k) the Frobenius norms of the
    networks' weights (every part of z a controller marks as weights, a Law's too), named by
    ``weight_names``, with what each estimates in ``weight_labels`` ("" when not said).

    Attributes:
        status: One of :data:`STATUSES`.
        t_end: Time the run stopped [s].
        message: Why it stopped early ("" when completed).
        config: The full configuration (robot, plant, controller, reference, dt, ...).
        bound: The bound b (n,) on |e1|.
        ka, kb: For a time-varying barrier (``--bound joint-limits``), the bounds -k_a < e1 < k_b at
            every sample (m, n); None otherwise (then both are ``bound``).
        constrained: Whether the controller used the log barrier.
        wall_seconds: Wall time of the integration [s], numba's compilation left out.
        compile_seconds: Wall time numba spent compiling or loading the kernels during the run [s]
            (0 when they were already in memory).
        gain_names: The controller's gains (its ``gains``: the fields ``--k1``, ``--k2`` set), which
            :meth:`summary` reports per joint.
    """

    t: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    qd: np.ndarray
    dqd: np.ndarray
    e1: np.ndarray
    e2: np.ndarray
    tau: np.ndarray
    dtau: np.ndarray
    fdis: np.ndarray
    dq_hat: np.ndarray
    weight_norms: np.ndarray
    bound: np.ndarray
    z_final: np.ndarray = field(default_factory=lambda: np.zeros(0))
    ka: np.ndarray | None = None
    kb: np.ndarray | None = None
    weight_names: list[str] = field(default_factory=list)
    weight_labels: list[str] = field(default_factory=list)
    gain_names: list[str] = field(default_factory=list)
    joint_names: list[str] = field(default_factory=list)
    status: str = "completed"
    t_end: float = 0.0
    message: str = ""
    constrained: bool = True
    config: dict[str, Any] = field(default_factory=dict)
    wall_seconds: float = 0.0
    compile_seconds: float = 0.0
    steps: int = 0
    rejected_steps: int = 0
    versions: dict[str, str] = field(default_factory=dict)

    # ------------------------------------------------------------------ judging
    @property
    def n(self) -> int:
        """Number of joints."""
        return int(self.q.shape[1])

    @property
    def completed(self) -> bool:
        """True when the run reached its duration."""
        return self.status == "completed"

    def max_abs_e1(self) -> np.ndarray:
        """max_t |e1_i(t)| per joint (n,)."""
        return np.abs(self.e1).max(axis=0)

    def rms_e1(self, after: float = 5.0) -> np.ndarray:
        """RMS of e1 per joint over t >= after (n,); NaN where no sample is that late."""
        sel = self.t >= after
        if not np.any(sel):
            return np.full(self.n, np.nan)
        return np.sqrt(np.mean(self.e1[sel] ** 2, axis=0))

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(k_a, k_b) (m, n): the bounds -k_a < e1 < k_b at every sample (both b for a fixed bound)."""
        if self.ka is not None and self.kb is not None:
            return self.ka, self.kb
        b = np.broadcast_to(self.bound, self.e1.shape)
        return b, b

    def joint_limits(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(lower, upper) (n,) of a run with the joint-limit barrier (+-inf where a joint has none),
        from its configuration; None for any other run."""
        bar = self.config.get("controller", {}).get("barrier", {})
        lo, hi = bar.get("lower"), bar.get("upper")
        if lo is None or hi is None or len(lo) != self.n:
            return None
        as_array = lambda v, inf: np.array([inf if x is None else x for x in v], dtype=float)  # noqa: E731
        return as_array(lo, -np.inf), as_array(hi, np.inf)

    def bound_ratio(self) -> np.ndarray:
        """e1 over the bound of its side at every sample (m, n): |e1|/b, or e1/k_b and -e1/k_a; >= 1 is outside."""
        return bound_ratio(self.e1, *self.bounds())

    def violated(self) -> bool:
        """True when e1 reached its bound (|e1_i| >= b_i, or -k_a, k_b) at any sample or the run stopped on it."""
        return self.status == "constraint_violated" or bool(np.any(self.bound_ratio() >= 1.0))

    def first_violation_time(self) -> float | None:
        """First sample time with e1 at or past its bound on some joint, or None."""
        hit = np.any(self.bound_ratio() >= 1.0, axis=1)
        if np.any(hit):
            return float(self.t[np.argmax(hit)])
        return self.t_end if self.status == "constraint_violated" else None

    def min_barrier_margin(self) -> np.ndarray:
        """min_t (b_i - |e1_i|) per joint (n,) (k_b - e1 or k_a + e1, the side e1 is on, for a
        time-varying barrier); negative where the bound was crossed."""
        ka, kb = self.bounds()
        return np.where(self.e1 > 0, kb - self.e1, ka + self.e1).min(axis=0)

    def velocity_limits(self) -> np.ndarray | None:
        """v_max (n,) of a velocity-limited run (inf where a joint has none), from its configuration;
        None for any other run."""
        v = self.config.get("velocity_limit")
        if v is None or len(v) != self.n:
            return None
        return np.array([np.inf if x is None else float(x) for x in v])

    def velocity_limit_exceeded(self) -> dict[str, Any] | None:
        """For a velocity-limited run (``--velocity-limits``; None otherwise): per joint the max of
        |q'_i| / v_max,i over the samples (``max_abs_dq_over_v_max``), the first sample time it
        reached 1 (``first_time``, None when never), the max of |e2_i| / kc_i (``max_abs_e2_over_kc``:
        >= 1 is outside the velocity barrier, whose guarantee needs the exact model) and the first
        time it reached 1 (``left_barrier_time``), the bound kc used, and ``exceeded``: whether any
        joint reached its limit."""
        vmax = self.velocity_limits()
        if vmax is None:
            return None
        over = np.abs(self.dq) / vmax if self.t.size else np.zeros((0, self.n))
        hit = over >= 1.0
        kc = self.config.get("controller", {}).get("velocity_bound")
        e2 = np.abs(self.e2) / np.asarray(kc, dtype=float) if kc is not None else np.zeros_like(over)
        return {
            "exceeded": bool(hit.any()),
            "max_abs_dq_over_v_max": _nan_to_none(over.max(axis=0)) if self.t.size else [None] * self.n,
            "first_time": self._first_times(hit),
            "max_abs_e2_over_kc": _nan_to_none(e2.max(axis=0)) if self.t.size and kc is not None else None,
            "left_barrier_time": self._first_times(e2 >= 1.0) if kc is not None else None,
            "velocity_bound": _nan_to_none(np.asarray(kc, dtype=float)) if kc is not None else None,
        }

    def _first_times(self, hit: np.ndarray) -> list[float | None]:
        """Per joint, the first sample time where ``hit`` (m, n) holds, None where it never does."""
        return [float(self.t[np.argmax(hit[:, i])]) if hit[:, i].any() else None for i in range(self.n)]

    def stopped_at_velocity_limit(self) -> SimulationResult:
        """This result ended at the first sample where some |q'_i| reached v_max,i (status
        ``velocity_limit_exceeded``, the samples after it dropped), or itself when none did, or
        only when the run ended for another reason. What ``stop_on_violation=True`` gives a
        velocity-limited run."""
        vmax = self.velocity_limits()
        if vmax is None or not self.t.size:
            return self
        hit = np.any(np.abs(self.dq) >= vmax, axis=1)
        k = int(np.argmax(hit))
        if not hit[k] or (self.status != "completed" and self.t[k] >= self.t_end):
            return self
        i = int(np.argmax(np.abs(self.dq[k]) / vmax))
        cut = {name: getattr(self, name)[: k + 1] for name in _CUT}
        cut.update({name: getattr(self, name)[: k + 1] for name in _OPTIONAL if getattr(self, name) is not None})
        t = float(self.t[k])
        msg = (
            f"|q'| reached the velocity limit on joint {self.joint_names[i]!r} "
            f"({abs(self.dq[k, i]) / vmax[i]:.4g} v_max, v_max = {vmax[i]:.4g}) at t = {t:.6g} s"
        )
        return dataclasses.replace(self, **cut, status="velocity_limit_exceeded", t_end=t, message=msg)

    def max_abs_tau(self) -> np.ndarray:
        """max_t |tau_i| per joint (n,) [N m]."""
        return np.abs(self.tau).max(axis=0)

    def effort_limits(self) -> np.ndarray:
        """The effort limit each joint was run with (n,) [N m or N]; inf where none (or saturation off)."""
        plant = self.config.get("plant", {})
        lims = plant.get("effort_limits") or [None] * self.n
        if not plant.get("saturation", False):
            lims = [None] * self.n
        return np.array([np.inf if v is None else float(v) for v in lims])

    def effort_limits_or_none(self) -> list[float | None]:
        """:meth:`effort_limits` for JSON: None where a joint had no limit."""
        return [None if not np.isfinite(v) else float(v) for v in self.effort_limits()]

    def saturated_fraction(self) -> np.ndarray:
        """Per joint, the fraction of samples at which the received torque sat at its limit (n,)."""
        if self.t.size == 0:
            return np.zeros(self.n)
        lim = self.effort_limits()
        return np.mean(np.abs(self.dtau) >= lim * (1 - 1e-9), axis=0)

    def control_energy(self) -> np.ndarray:
        """integral tau_i^2 dt per joint (n,) [N^2 m^2 s] (trapezoid on the samples)."""
        if self.t.size < 2:
            return np.zeros(self.n)
        y = self.tau**2
        return np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(self.t)[:, None], axis=0)

    def summary(self) -> dict[str, Any]:
        """The metrics as a JSON-friendly dict (what ``summary.json`` holds)."""
        fv = self.first_violation_time()
        ctrl = self.config.get("controller", {})
        return {
            "status": self.status,
            "message": self.message,
            "t_end": self.t_end,
            "controller": ctrl.get("type"),
            "label": self.config.get("label"),
            "constrained": self.constrained,
            "integrator": self.config.get("integrator", "rk4"),
            "joint_names": list(self.joint_names),
            "bound": self.bound.tolist(),
            **_gains(ctrl, self.n, self.gain_names),
            "max_abs_e1": self.max_abs_e1().tolist(),
            "rms_e1_after_5s": _nan_to_none(self.rms_e1()),
            **(
                {"rms_e1_after_5s_note": "null: the run ends before t = 5 s, the start-up transient the RMS leaves out"}
                if self.t_end <= 5.0
                else {}
            ),  # fmt: skip
            "velocity_limit_exceeded": self.velocity_limit_exceeded(),
            **self._performance(),
            "violated": self.violated(),
            "first_violation_time": fv,
            "min_barrier_margin": self.min_barrier_margin().tolist(),
            "max_abs_tau": self.max_abs_tau().tolist(),
            "max_abs_dtau": np.abs(self.dtau).max(axis=0).tolist() if self.t.size else [0.0] * self.n,
            "effort_limit": self.effort_limits_or_none(),
            "saturated_fraction": self.saturated_fraction().tolist(),
            "control_energy": self.control_energy().tolist(),
            "duration": self.config.get("duration"),
            "dt": self.config.get("dt"),
            "wall_seconds": self.wall_seconds,
            "compile_seconds": self.compile_seconds,
            "steps": self.steps,
            "rejected_steps": self.rejected_steps,
            "us_per_step": 1e6 * self.wall_seconds / self.steps if self.steps else None,
        }

    # --------------------------------------------------------------- display
    def __repr__(self) -> str:
        """One line (status, what ran, samples, the worst joint), not every array."""
        from ._display import result_repr

        return result_repr(self)

    def _repr_html_(self) -> str:
        """A notebook's view: status and its reason, per joint max |e1|/b, max |tau| against its
        limit and the share of samples at the limit, and a small plot of e1 over its bound."""
        from ._display import result_html

        return result_html(self)

    def show(
        self,
        *,
        out: str | os.PathLike[str] | None = None,
        max_inline_bytes: int | None = None,
        display: Any = None,
        **record_options: Any,
    ) -> None:
        """Record this run and show it: in a notebook (Jupyter, JupyterLab, VS Code, Colab) the
        self-contained recording inline, as a sandboxed ``<iframe srcdoc>`` (no server, no file
        beside the notebook, nothing fetched); above ``max_inline_bytes`` (default 20 MB), or
        outside a notebook, the file is kept (``out``, or a new ``nlinkbln-recording-N.html`` in
        the working folder), offered as a link and its path said.

        Args:
            out: Where to keep the recording, an ``.html`` file (default: nowhere when it is
                shown inline).
            max_inline_bytes: The largest recording shown inline [bytes].
            display: Shows HTML (default: IPython's ``display`` in a notebook, none elsewhere).
            record_options: :func:`nlinkbln.recording.record`'s ``fps``, ``speed``, ``ghost``,
                ``path_line``, ``visual``, ``package_dirs``, ``look``, ``size_budget``.

        Raises:
            ResultFileError: The run does not name a robot that can be loaded.
            ConfigurationError: ``max_inline_bytes`` not a whole number >= 0, or a bad option.
        """
        from ._recorder import show_result  # the recorder reads a result's arrays, never this module

        show_result(self, out=out, max_inline_bytes=max_inline_bytes, display=display, **record_options)

    def _performance(self) -> dict[str, Any]:
        """``{"prescribed_performance": ...}`` for a run with the prescribed-performance barrier (its
        rho, settling times: :func:`nlinkbln.barriers.prescribed.performance`), else nothing."""
        from ._settling import performance

        p = performance(self)
        return {} if p is None else {"prescribed_performance": p}

    # ------------------------------------------------------------ save / load
    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write a ``.npz`` holding every array plus a JSON document (config, metrics, versions).

        The file is written to a temporary name beside the target and renamed, so an
        interrupted save never leaves a half-written result.
        """
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_suffix(".npz")
        path.parent.mkdir(parents=True, exist_ok=True)
        meta = {
            "format": _FORMAT,
            "status": self.status,
            "t_end": self.t_end,
            "message": self.message,
            "constrained": self.constrained,
            "weight_names": self.weight_names,
            "weight_labels": self.weight_labels,
            "gain_names": self.gain_names,
            "joint_names": self.joint_names,
            "config": self.config,
            "wall_seconds": self.wall_seconds,
            "compile_seconds": self.compile_seconds,
            "steps": self.steps,
            "rejected_steps": self.rejected_steps,
            "versions": self.versions,
            "metrics": self.summary(),
        }
        arrays = {name: np.asarray(getattr(self, name)) for name in _ARRAYS}
        arrays.update({name: np.asarray(getattr(self, name)) for name in _OPTIONAL if getattr(self, name) is not None})
        arrays["meta_json"] = np.array(json.dumps(meta, allow_nan=True))
        write_atomic(path, lambda fh: _savez_fast(fh, arrays))
        return path

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> SimulationResult:
        """Read a result written by :meth:`save`.

        Raises:
            ResultFileError: Missing file, or not an nlinkbln result.
        """
        path = Path(path)
        if not path.is_file():
            raise ResultFileError(f"result file {str(path)!r} does not exist; give the result.npz a run wrote")
        try:
            with np.load(path, allow_pickle=False) as z:
                if "meta_json" not in z.files:
                    raise ResultFileError(f"{path} is an .npz file but not an nlinkbln result (no meta_json)")
                meta = json.loads(str(z["meta_json"]))
                arrays = {name: z[name] for name in _ARRAYS + _OPTIONAL if name in z.files}
        except (OSError, EOFError, ValueError, zipfile.BadZipFile, json.JSONDecodeError, zlib.error) as exc:
            raise ResultFileError(f"{path} is not a readable nlinkbln result ({type(exc).__name__}: {exc})") from None
        if meta.get("format") != _FORMAT:
            raise ResultFileError(f"{path}: unknown result format {meta.get('format')!r}, expected {_FORMAT!r}")
        missing = [n for n in _ARRAYS if n not in arrays]
        if missing:
            raise ResultFileError(f"{path}: result is missing arrays {missing}")
        if "gain_names" not in meta:  # a file from before gains were declared: the built-in names
            meta["gain_names"] = [
                g for g in ("k1", "K2", "kp", "kd") if g in meta.get("config", {}).get("controller", {})
            ]
        kw = {f.name: meta[f.name] for f in fields(cls) if f.name in meta and f.name not in _ARRAYS}
        return cls(**arrays, **kw)


def _gains(ctrl: dict[str, Any], n: int, names: list[str]) -> dict[str, Any]:
    """The controller's declared gains per joint (``names``: k1 and K2, PD's kp and kd, a Law's
    own): a number or vector as n values, a matrix as its diagonal, kept whole as ``NAME_matrix``
    when it is not diagonal. A value of another shape is reported as given."""
    out: dict[str, Any] = {}
    for name in names:
        if name not in ctrl:
            continue
        try:
            m = np.asarray(ctrl[name], dtype=float)
            if m.ndim == 2 and m.shape == (n, n):
                out[name] = np.diag(m).tolist()
                if np.any(m != np.diag(np.diag(m))):
                    out[f"{name}_matrix"] = m.tolist()
            else:
                out[name] = np.broadcast_to(m, (n,)).tolist()
        except (TypeError, ValueError):
            out[name] = ctrl[name]
    return out


def _nan_to_none(a: np.ndarray) -> list[float | None]:
    return [None if not np.isfinite(v) else float(v) for v in a]
