"""The EM reference: NDI Aurora recordings reduced to the joint angle.

EM recordings are read from the tool-tracking CSV that NDI's software exports (one group of Q0, Qx, Qy, Qz,
Tx, Ty, Tz columns per tool in each row, or one row per tool with a port column) and from the log this
package writes from scikit-surgerynditracker (``t_s, frame, port, q0, qx, qy, qz, x_mm, y_mm, z_mm,
quality``). The relative rotation of the distal sensor to the proximal sensor is reduced to the angle about
the hinge axis exactly as the vision angle is (swing-twist), with its own zero.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import ConfigError
from ..geometry import average_rotations, check_axis, matrix_to_rotvec, quaternion_to_matrix, swing_twist
from .stats import resample

QUAT_COLS = ("q0", "qx", "qy", "qz")
POS_COLS = ("tx", "ty", "tz")


@dataclass
class ToolTrack:
    """One EM sensor over time: quaternions (n, 4) w, x, y, z; positions (n, 3) mm; quality (n,) (NaN =
    missing); NaN rows where the tool was not seen."""

    name: str
    quaternion: np.ndarray
    position_mm: np.ndarray
    quality: np.ndarray


@dataclass
class EmRecording:
    t_s: np.ndarray
    frame: np.ndarray
    tools: dict[str, ToolTrack]

    def tool(self, name: str) -> ToolTrack:
        if name not in self.tools:
            raise ConfigError(f"the EM recording has no tool {name!r}; it has {', '.join(sorted(self.tools))}")
        return self.tools[name]


def _num(text: str) -> float:
    try:
        return float(text)
    except (TypeError, ValueError):
        return math.nan


def read_em_csv(path: str | Path, fps: float = 40.0) -> EmRecording:
    """Read an EM recording (NDI export, or this package's scikit-surgerynditracker log); see the module doc.

    Time: a ``t_s`` column, else a ``time``/``timestamp`` column in seconds, else frame number / ``fps``."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"EM recording {path} does not exist")
    try:
        with path.open(newline="", encoding="utf-8", errors="replace") as fh:
            rows = [r for r in csv.reader(fh) if r and any(c.strip() for c in r)]
    except csv.Error as exc:
        raise ConfigError(f"{path}: not a readable CSV ({exc})") from None
    if len(rows) < 2:
        raise ConfigError(f"{path}: empty EM recording")
    header = [h.strip().lower() for h in rows[0]]
    body = [r for r in rows[1:] if len(r) >= len(header)]  # a cut or damaged line is left out
    if not body:
        raise ConfigError(f"{path}: no complete line of samples (each needs {len(header)} columns)")
    if "port" in header and header.count("q0") == 1:  # long format: one row per tool and sample
        return _read_long(path, header, body, fps)
    groups = [i for i, h in enumerate(header) if h == "q0"]
    if not groups:
        raise ConfigError(f"{path}: no Q0/Qx/Qy/Qz columns: not an NDI tool-tracking export")
    tools: dict[str, ToolTrack] = {}
    for k, g in enumerate(groups):
        try:
            idx_q = [header.index(c, g) for c in QUAT_COLS]
            idx_t = [header.index(c, g) for c in POS_COLS]
        except ValueError:
            raise ConfigError(f"{path}: tool {k + 1} lacks one of Q0, Qx, Qy, Qz, Tx, Ty, Tz") from None
        end = groups[k + 1] if k + 1 < len(groups) else len(header)
        err_idx = next((i for i in range(g, end) if header[i] in ("error", "rms error", "quality")), None)
        port_idx = next((i for i in range(max(0, g - 6), g) if header[i].startswith("port")), None)
        name = body[0][port_idx].strip() if port_idx is not None and body[0][port_idx].strip() else str(k + 1)
        q = np.array([[_num(r[i]) if i < len(r) else math.nan for i in idx_q] for r in body])
        p = np.array([[_num(r[i]) if i < len(r) else math.nan for i in idx_t] for r in body])
        e = np.array([_num(r[err_idx]) if err_idx is not None and err_idx < len(r) else math.nan for r in body])
        tools[name] = ToolTrack(name, q, p, e)
    frame = _column(header, body, ("frame", "frame#", "frame number"))
    t = _time(header, body, frame, fps)
    return EmRecording(t, frame, tools)


def _column(header: list[str], body: list[list[str]], names: tuple[str, ...]) -> np.ndarray:
    for n in names:
        if n in header:
            i = header.index(n)
            return np.array([_num(r[i]) if i < len(r) else math.nan for r in body])
    return np.arange(len(body), dtype=float)


def _time(header: list[str], body: list[list[str]], frame: np.ndarray, fps: float) -> np.ndarray:
    for n in ("t_s", "time_s", "time", "timestamp"):
        if n in header:
            return _column(header, body, (n,))
    return (frame - frame[0]) / fps


def _read_long(path: Path, header: list[str], body: list[list[str]], fps: float) -> EmRecording:
    ip = header.index("port")
    frame_all = _column(header, body, ("frame",))
    t_all = _time(header, body, frame_all, fps)
    keys = sorted(set(np.round(t_all[np.isfinite(t_all)], 9)))
    if not keys:
        raise ConfigError(f"{path}: no sample has a time stamp")
    index = {k: i for i, k in enumerate(keys)}
    n = len(keys)
    tools: dict[str, ToolTrack] = {}
    missing = [c for c in QUAT_COLS if c not in header]
    if missing:
        raise ConfigError(f"{path}: no column(s) {', '.join(missing)}: each sample needs its quaternion "
                          "q0, qx, qy, qz")
    qi = [header.index(c) for c in QUAT_COLS]
    pos_names = ("x_mm", "y_mm", "z_mm") if "x_mm" in header else POS_COLS
    try:
        pi = [header.index(c) for c in pos_names]
    except ValueError:
        raise ConfigError(f"{path}: no position columns (x_mm, y_mm, z_mm or Tx, Ty, Tz)") from None
    iq = header.index("quality") if "quality" in header else None
    frames = np.full(n, np.nan)
    for r, t, f in zip(body, t_all, frame_all, strict=True):
        if len(r) < len(header) or not math.isfinite(t):
            continue  # a cut or damaged line
        name = r[ip].strip()
        if name not in tools:
            tools[name] = ToolTrack(name, np.full((n, 4), np.nan), np.full((n, 3), np.nan), np.full(n, np.nan))
        k = index[round(t, 9)]
        tools[name].quaternion[k] = [_num(r[i]) for i in qi]
        tools[name].position_mm[k] = [_num(r[i]) for i in pi]
        if iq is not None:
            tools[name].quality[k] = _num(r[iq])
        frames[k] = f
    return EmRecording(np.array(keys), frames, tools)


def write_em_log(path: str | Path, t_s: np.ndarray, tracks: dict[str, ToolTrack]) -> None:
    """Write an EM recording in this package's log format (one row per tool and sample)."""
    with Path(path).open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(["t_s", "frame", "port", *QUAT_COLS, "x_mm", "y_mm", "z_mm", "quality"])
        for k, t in enumerate(t_s):
            for name, tr in tracks.items():
                if not np.all(np.isfinite(tr.quaternion[k])):
                    continue
                w.writerow([f"{t:.6f}", k, name, *(f"{v:.9f}" for v in tr.quaternion[k]),
                            *(f"{v:.5f}" for v in tr.position_mm[k]), f"{tr.quality[k]:.4f}"])


def relative_rotations(rec: EmRecording, proximal: str, distal: str) -> list[np.ndarray | None]:
    """prox_R_dist per sample (None where either sensor is missing)."""
    p, d = rec.tool(proximal), rec.tool(distal)
    out: list[np.ndarray | None] = []
    for qp, qd in zip(p.quaternion, d.quaternion, strict=True):
        if not (np.all(np.isfinite(qp)) and np.all(np.isfinite(qd))) or np.linalg.norm(qp) < 0.5:
            out.append(None)
            continue
        out.append(quaternion_to_matrix(qp).T @ quaternion_to_matrix(qd))
    return out


def estimate_axis(rotations: list[np.ndarray], zero_R: np.ndarray) -> np.ndarray:
    """The hinge axis (in the proximal sensor frame) that best explains zero-corrected relative rotations:
    the principal direction of their rotation vectors."""
    vs = np.array([matrix_to_rotvec(R @ zero_R.T) for R in rotations])
    big = vs[np.linalg.norm(vs, axis=1) > math.radians(3)]
    if len(big) < 3:
        raise ConfigError("the EM recording turns less than 3 deg: the hinge axis cannot be estimated from it")
    _, _, vt = np.linalg.svd(big, full_matrices=False)
    a = vt[0]
    return a if a @ big.mean(0) >= 0 else -a


@dataclass(frozen=True)
class EmAngles:
    t_s: np.ndarray
    angle_deg: np.ndarray
    swing_deg: np.ndarray
    axis: np.ndarray
    zero_R: np.ndarray


def em_joint_angles(
    rec: EmRecording, proximal: str, distal: str, axis: np.ndarray | None = None,
    zero_mask: np.ndarray | None = None, sign_reference: tuple[np.ndarray, np.ndarray] | None = None,
) -> EmAngles:
    """The joint angle from two EM sensors: relative rotation, zero offset (robust mean over ``zero_mask``
    samples, by default the first 5% of the recording, taken with the joint at 0 deg), twist about
    ``axis`` (estimated from the motion when None). An estimated axis has no known sign; with
    ``sign_reference`` (t_s, angle_deg) of another method the sign that agrees with it is chosen."""
    rels = relative_rotations(rec, proximal, distal)
    valid = np.array([R is not None for R in rels])
    if valid.sum() < 2:
        raise ConfigError(f"tools {proximal} and {distal} are seen together in {valid.sum()} sample(s) only")
    if zero_mask is None:
        zero_mask = np.zeros(len(rels), bool)
        zero_mask[: max(2, len(rels) // 20)] = True
    zs = [R for R, z in zip(rels, zero_mask, strict=True) if z and R is not None]
    if not zs:
        raise ConfigError("no EM sample in the zero interval")
    zero_R, _ = average_rotations(zs, outlier_deg=2.0)
    good = [R for R in rels if R is not None]
    a = estimate_axis(good, zero_R) if axis is None else check_axis(axis)
    ang, sw = np.full(len(rels), np.nan), np.full(len(rels), np.nan)
    for k, R in enumerate(rels):
        if R is not None:
            tw, s = swing_twist(R @ zero_R.T, a)
            ang[k], sw[k] = math.degrees(tw), math.degrees(s)
    if axis is None and sign_reference is not None:
        ref = resample(sign_reference[0], sign_reference[1], rec.t_s)
        ok = np.isfinite(ref) & np.isfinite(ang)
        if ok.sum() > 3 and float(np.dot(ref[ok], ang[ok])) < 0:
            a, ang = -a, -ang
    return EmAngles(rec.t_s, ang, sw, a, zero_R)
